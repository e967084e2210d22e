//! The Gymnasium MuJoCo task shape on a [`PlanarBody`]: observation, reward, termination,
//! reset noise.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::body::{PhysicsSettings, PlanarBody};
use super::morphology::Morphology;
use crate::env::{validate_action, BoxSpace, Env, EnvError, Step};

/// Episode length of every locomotion task.
pub const MAX_EPISODE_STEPS: usize = 1000;

/// When a hopper or walker counts as healthy (Gymnasium's `is_healthy`).
#[derive(Debug, Clone, PartialEq)]
pub struct Healthy {
    /// Reward for every step that ends healthy.
    pub reward: f32,
    /// Open interval for the torso height `qpos[1]`.
    pub z_range: [f32; 2],
    /// Open interval for the torso pitch `qpos[2]`.
    pub pitch_range: [f32; 2],
    /// Bound on |qpos[2..]| and |qvel| (the hopper's `healthy_state_range`).
    pub state_bound: f32,
}

impl Healthy {
    pub fn check(&self, qpos: &[f32], qvel: &[f32]) -> bool {
        let inside = |v: f32, r: [f32; 2]| r[0] < v && v < r[1];
        inside(qpos[1], self.z_range)
            && inside(qpos[2], self.pitch_range)
            && qpos[2..]
                .iter()
                .chain(qvel)
                .all(|v| v.abs() < self.state_bound)
    }
}

/// Gymnasium's `reset_noise_scale` in its two forms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ResetNoise {
    /// qpos and qvel each + U(−c, c) (hopper, walker2d).
    Uniform(f32),
    /// qpos + U(−c, c), qvel + c·N(0, 1) (half-cheetah).
    UniformPositionNormalVelocity(f32),
}

/// Everything that makes a body a task.
#[derive(Debug, Clone, PartialEq)]
pub struct LocomotionTask {
    pub id: &'static str,
    pub morphology: Morphology,
    /// Seconds per env step (MuJoCo timestep × frame skip).
    pub control_period: f32,
    pub ctrl_cost_weight: f32,
    /// MuJoCo's `ref` of the rootz slide joint: the observed height is `z − z₀ + ref` with z₀
    /// the torso's height in the XML (hopper, walker2d: ref = z₀, so the height is absolute;
    /// cheetah: ref 0, so it is the displacement).
    pub root_z_ref: f32,
    /// `None`: the episode only ends at the time limit.
    pub healthy: Option<Healthy>,
    /// Observed velocities are clipped to ±this (hopper, walker2d).
    pub velocity_clip: Option<f32>,
    pub reset_noise: ResetNoise,
    /// How rapier integrates a control period; chosen per body by measurement (see the
    /// constructors) to keep joint-limit overshoot and floor penetration small.
    pub physics: PhysicsSettings,
}

/// Reward of one step, split into its terms (the reward-decomposition test checks the sum).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardTerms {
    /// Δx of the torso origin / control period.
    pub forward_velocity: f32,
    pub healthy_bonus: f32,
    pub ctrl_cost: f32,
}

impl RewardTerms {
    pub fn total(&self) -> f32 {
        self.forward_velocity + self.healthy_bonus - self.ctrl_cost
    }
}

/// A locomotion task as an [`Env`].
///
/// Observation: `qpos[1..]` (torso height, pitch, joint angles; root x excluded) followed by
/// `qvel` (clipped to ±10 for hopper and walker2d). Action in [−1, 1]ⁿ, torque = gear·action.
pub struct LocomotionEnv {
    task: LocomotionTask,
    body: PlanarBody,
    rng: ChaCha8Rng,
    elapsed: usize,
    needs_reset: bool,
    last_terms: Option<RewardTerms>,
}

impl LocomotionEnv {
    pub fn new(task: LocomotionTask) -> Self {
        let body = PlanarBody::new(task.morphology.clone(), task.control_period, task.physics);
        let mut env = Self {
            task,
            body,
            rng: ChaCha8Rng::seed_from_u64(0),
            elapsed: 0,
            needs_reset: true,
            last_terms: None,
        };
        let qpos = env.initial_qpos();
        let zeros = vec![0.0; qpos.len()];
        env.set_mujoco_state(&qpos, &zeros);
        env
    }

    pub fn task(&self) -> &LocomotionTask {
        &self.task
    }

    pub fn body(&self) -> &PlanarBody {
        &self.body
    }

    /// Mutable access for tests and tools that place the body by hand.
    pub fn body_mut(&mut self) -> &mut PlanarBody {
        &mut self.body
    }

    /// The reward terms of the last step.
    pub fn last_reward_terms(&self) -> Option<RewardTerms> {
        self.last_terms
    }

    /// MuJoCo's `init_qpos`: the zero pose with the torso where the XML puts it.
    pub fn initial_qpos(&self) -> Vec<f32> {
        let mut qpos = vec![0.0; 3 + self.task.morphology.num_joints()];
        qpos[0] = self.task.morphology.links[0].origin[0];
        qpos[1] = self.task.root_z_ref;
        qpos
    }

    /// MuJoCo's qpos/qvel of the current state (root height measured against `root_z_ref`).
    pub fn mujoco_state(&self) -> (Vec<f32>, Vec<f32>) {
        let (mut qpos, qvel) = self.body.state();
        qpos[1] += self.task.root_z_ref - self.task.morphology.links[0].origin[1];
        (qpos, qvel)
    }

    /// Places the body at MuJoCo coordinates (the inverse of [`Self::mujoco_state`]).
    pub fn set_mujoco_state(&mut self, qpos: &[f32], qvel: &[f32]) {
        let mut body_qpos = qpos.to_vec();
        body_qpos[1] += self.task.morphology.links[0].origin[1] - self.task.root_z_ref;
        self.body.set_state(&body_qpos, qvel);
    }

    /// The observation of a MuJoCo state, in Gymnasium's layout.
    pub fn observe(&self, qpos: &[f32], qvel: &[f32]) -> Vec<f32> {
        let mut obs = Vec::with_capacity(qpos.len() - 1 + qvel.len());
        obs.extend_from_slice(&qpos[1..]);
        match self.task.velocity_clip {
            Some(c) => obs.extend(qvel.iter().map(|v| v.clamp(-c, c))),
            None => obs.extend_from_slice(qvel),
        }
        obs
    }

    fn is_healthy(&self, qpos: &[f32], qvel: &[f32]) -> bool {
        self.task
            .healthy
            .as_ref()
            .is_none_or(|h| h.check(qpos, qvel))
    }
}

impl Env for LocomotionEnv {
    fn id(&self) -> &str {
        self.task.id
    }

    fn observation_dim(&self) -> usize {
        2 * self.body.dof() - 1
    }

    fn action_space(&self) -> BoxSpace {
        BoxSpace::uniform(self.task.morphology.num_joints(), -1.0, 1.0)
    }

    fn max_episode_steps(&self) -> usize {
        MAX_EPISODE_STEPS
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        // A fresh world: rapier keeps warm-start impulses, contact manifolds and broad-phase
        // state between steps, which would make an episode depend on the ones before it.
        self.body = PlanarBody::new(
            self.task.morphology.clone(),
            self.task.control_period,
            self.task.physics,
        );
        let mut qpos = self.initial_qpos();
        let mut qvel = vec![0.0; qpos.len()];
        match self.task.reset_noise {
            ResetNoise::Uniform(c) => {
                qpos.iter_mut()
                    .for_each(|q| *q += self.rng.random_range(-c..=c));
                qvel.iter_mut()
                    .for_each(|v| *v += self.rng.random_range(-c..=c));
            }
            ResetNoise::UniformPositionNormalVelocity(c) => {
                qpos.iter_mut()
                    .for_each(|q| *q += self.rng.random_range(-c..=c));
                qvel.iter_mut().for_each(|v| {
                    let n: f32 = StandardNormal.sample(&mut self.rng);
                    *v += c * n
                });
            }
        }
        self.set_mujoco_state(&qpos, &qvel);
        self.elapsed = 0;
        self.needs_reset = false;
        self.last_terms = None;
        let (qpos, qvel) = self.mujoco_state();
        self.observe(&qpos, &qvel)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let n = self.task.morphology.num_joints();
        validate_action(self.task.id, action, n)?;
        if self.needs_reset {
            return Err(EnvError::NotReset {
                env: self.task.id.to_string(),
            });
        }
        let action: Vec<f32> = action.iter().map(|a| a.clamp(-1.0, 1.0)).collect();
        let torques: Vec<f32> = self
            .task
            .morphology
            .hinges()
            .zip(&action)
            .map(|(h, a)| h.gear * a)
            .collect();
        let x_before = self.body.state().0[0];
        self.body.advance(&torques);
        let (qpos, qvel) = self.mujoco_state();
        if qpos.iter().chain(&qvel).any(|v| !v.is_finite()) {
            self.needs_reset = true;
            return Err(EnvError::Unstable {
                env: self.task.id.to_string(),
                step: self.elapsed,
            });
        }
        self.elapsed += 1;
        let healthy = self.is_healthy(&qpos, &qvel);
        let terms = RewardTerms {
            forward_velocity: (qpos[0] - x_before) / self.task.control_period,
            healthy_bonus: match &self.task.healthy {
                Some(h) if healthy => h.reward,
                _ => 0.0,
            },
            ctrl_cost: self.task.ctrl_cost_weight * action.iter().map(|a| a * a).sum::<f32>(),
        };
        self.last_terms = Some(terms);
        let terminated = !healthy;
        let truncated = !terminated && self.elapsed >= MAX_EPISODE_STEPS;
        if terminated || truncated {
            self.needs_reset = true;
        }
        Ok(Step {
            observation: self.observe(&qpos, &qvel),
            reward: terms.total(),
            terminated,
            truncated,
        })
    }
}
