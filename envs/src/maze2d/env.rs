//! The maze2d point mass on rapier3d, with D4RL's MuJoCo dynamics.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rapier3d::prelude::*;

use super::layout::{cell_anchor, Cell, MazeLayout};
use crate::env::{validate_action, BoxSpace, Env, EnvError, Step};

/// Radius of the point mass (MuJoCo `particle` geom).
pub const BALL_RADIUS: f32 = 0.1;
/// MuJoCo's default geom density; rapier's default of 1 would make the ball 1000× lighter.
pub const BALL_DENSITY: f32 = 1000.0;
/// Mass of the ball: density × 4/3·π·r³ ≈ 4.18879.
pub const BALL_MASS: f32 =
    BALL_DENSITY * 4.0 / 3.0 * std::f32::consts::PI * BALL_RADIUS * BALL_RADIUS * BALL_RADIUS;
/// Slide-joint damping b of the MuJoCo model (force per unit velocity).
pub const JOINT_DAMPING: f32 = 1.0;
/// Actuator gear: force = 100 · action.
pub const ACTUATOR_GEAR: f32 = 100.0;
/// Physics and control period (frame skip 1).
pub const DT: f32 = 0.01;
/// D4RL clips each velocity component to this bound before every step.
pub const MAX_SPEED: f32 = 5.0;

/// Farthest the ball moves in one step: clipped speed plus one step of full force.
const MAX_TRAVEL_PER_STEP: f32 = (MAX_SPEED + DT * ACTUATOR_GEAR / BALL_MASS) * DT;

/// Reward of the maze task, always computed from the post-step position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RewardKind {
    /// 1 within 0.5 of the goal, else 0.
    Sparse,
    /// exp(−distance to the goal).
    Dense,
}

impl RewardKind {
    pub fn reward(self, position: [f32; 2], goal: [f32; 2]) -> f32 {
        let d = ((position[0] - goal[0]).powi(2) + (position[1] - goal[1]).powi(2)).sqrt();
        match self {
            RewardKind::Sparse => (d <= 0.5) as u8 as f32,
            RewardKind::Dense => (-d).exp(),
        }
    }
}

/// One step of MuJoCo's Euler integrator for a damped slide joint, which treats damping
/// implicitly: `v' = (M·v + dt·F) / (M + dt·b)`, then `x' = x + dt·v'`.
pub fn implicit_damped_velocity(velocity: f32, force: f32) -> f32 {
    (BALL_MASS * velocity + DT * force) / (BALL_MASS + DT * JOINT_DAMPING)
}

/// A D4RL maze2d task: a ball pushed by `100·action` through a maze of fixed walls.
///
/// Observation `[x, y, vx, vy]` in cell-centred coordinates (see [`super::layout`]); action
/// `[fx, fy]` in [−1, 1]². Episodes never terminate; they are truncated at the layout's limit.
pub struct Maze2dEnv {
    id: String,
    layout: MazeLayout,
    reward_kind: RewardKind,
    world: PhysicsWorld,
    ball: RigidBodyHandle,
    rng: ChaCha8Rng,
    elapsed: usize,
    needs_reset: bool,
    /// The stitching tasks' start cells (empty: D4RL's start in any free cell).
    task_starts: Vec<Cell>,
}

impl Maze2dEnv {
    /// A maze task; `id` is its registry id (see [`crate::registry`]).
    pub fn new(id: impl Into<String>, layout: MazeLayout, reward_kind: RewardKind) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::ZERO;
        world.integration_parameters.dt = DT;
        // One substep makes rapier's integration exactly MuJoCo's semi-implicit Euler step
        // (`x' = x + dt·v'`); more substeps would integrate the position along the way.
        world.integration_parameters.num_solver_iterations = 1;
        // Recycled contacts may be up to 5 cm stale, a whole step at top speed: the ball would
        // sink into walls it reaches between full narrow-phase updates.
        world.integration_parameters.contact_recycling = false;
        // Speculative contacts must reach further than the ball can travel in one step
        // (≈ 5.24 m/s · dt), or a wall first touched mid-step is entered before it is seen.
        world.integration_parameters.normalized_prediction_distance = 2.0 * MAX_TRAVEL_PER_STEP;
        // Those speculative contacts already stop the ball at any speed the env allows, so
        // rapier's CCD sweep only costs time (`bench envs` measures a step).
        world.integration_parameters.max_ccd_substeps = 0;
        // One voxel per wall cell: parry's voxel contacts know which faces are shared with a
        // neighbour, so a ball sliding along a straight wall never catches on the seams between
        // cells (separate boxes give it ghost contacts at every seam). Voxel k spans
        // [k, k+1]; the offset puts cell (row, col) on [row ± 0.5] × [col ± 0.5].
        let cells: Vec<IVector> = (0..layout.height())
            .flat_map(|r| (0..layout.width()).map(move |c| (r, c)))
            .filter(|&cell| layout.is_wall(cell))
            .map(|(r, c)| IVector::new(r as i32, c as i32, 0))
            .collect();
        let walls = ColliderBuilder::voxels(Vector::ONE, &cells)
            .translation(Vector::splat(-0.5))
            .friction(1.0)
            .restitution(0.0);
        world.colliders.insert(walls);
        // MuJoCo's two slide joints: translation in the plane, no rotation.
        let body = RigidBodyBuilder::dynamic()
            .enabled_translations(true, true, false)
            .lock_rotations()
            .can_sleep(false);
        let collider = ColliderBuilder::ball(BALL_RADIUS)
            .density(BALL_DENSITY)
            .friction(1.0)
            .restitution(0.0);
        let (ball, _) = world.insert(body, collider);
        let start = cell_anchor(layout.goal());
        let mut env = Self {
            id: id.into(),
            layout,
            reward_kind,
            world,
            ball,
            rng: ChaCha8Rng::seed_from_u64(0),
            elapsed: 0,
            needs_reset: true,
            task_starts: Vec::new(),
        };
        env.set_state([start[0], start[1], 0.0, 0.0]);
        env
    }

    /// The maze's stitching tasks: every episode starts in one of
    /// [`MazeLayout::stitch_task_starts`] (task `seed mod tasks` for `reset(Some(seed))`, so
    /// consecutive seeds take the tasks in turn) and drives to the same goal, rewarded as the
    /// maze rewards it.
    pub fn with_stitch_tasks(mut self) -> Self {
        self.task_starts = self.layout.stitch_task_starts();
        self
    }

    /// The start cells episodes begin in (empty: any free cell, as D4RL).
    pub fn task_starts(&self) -> &[Cell] {
        &self.task_starts
    }

    pub fn layout(&self) -> &MazeLayout {
        &self.layout
    }

    pub fn reward_kind(&self) -> RewardKind {
        self.reward_kind
    }

    /// The fixed evaluation goal: D4RL's integer qpos of the `G` cell, 0.2 off its centre
    /// towards +row, +col (see [`super::layout`]).
    pub fn goal(&self) -> [f32; 2] {
        self.layout.goal_point()
    }

    /// The task reward at a position.
    pub fn reward_at(&self, position: [f32; 2]) -> f32 {
        self.reward_kind.reward(position, self.goal())
    }

    /// The current `[x, y, vx, vy]`.
    pub fn state(&self) -> [f32; 4] {
        let body = &self.world.bodies[self.ball];
        let p = body.translation();
        let v = body.linvel();
        [p.x, p.y, v.x, v.y]
    }

    /// Places the ball; does not touch the episode clock.
    pub fn set_state(&mut self, state: [f32; 4]) {
        let body = &mut self.world.bodies[self.ball];
        body.set_translation(Vector::new(state[0], state[1], 0.0), true);
        body.set_linvel(Vector::new(state[2], state[3], 0.0), true);
        body.reset_forces(true);
    }

    /// One physics step under `action`, without episode bookkeeping or reward: the dynamics
    /// of D4RL's `MazeEnv.step` (clip action, clip velocity, one MuJoCo step).
    pub fn simulate(&mut self, action: &[f32]) -> Result<[f32; 4], EnvError> {
        validate_action(&self.id, action, 2)?;
        let [_, _, vx, vy] = self.state();
        let velocity = [
            vx.clamp(-MAX_SPEED, MAX_SPEED),
            vy.clamp(-MAX_SPEED, MAX_SPEED),
        ];
        let mut push = [0.0f32; 2];
        for axis in 0..2 {
            let force = ACTUATOR_GEAR * action[axis].clamp(-1.0, 1.0);
            // Push by the actuator force plus MuJoCo's implicit damping force −b·v', so that
            // rapier's explicit `v += dt·F/M` lands exactly on MuJoCo's implicit update.
            push[axis] = force - JOINT_DAMPING * implicit_damped_velocity(velocity[axis], force);
        }
        let body = &mut self.world.bodies[self.ball];
        body.set_linvel(Vector::new(velocity[0], velocity[1], 0.0), true);
        body.reset_forces(true);
        body.add_force(Vector::new(push[0], push[1], 0.0), true);
        self.world.step();
        Ok(self.state())
    }

    /// D4RL's reset distribution: a uniformly chosen free cell's integer qpos (goal cell
    /// included) plus U(−0.1, 0.1) on each coordinate, velocity ~ N(0, 0.1²).
    /// D4RL's reset: a start cell's anchor with U(−0.1, 0.1) per axis and N(0, 0.1) velocity;
    /// the cell is any free one, or with stitching tasks task `task` (drawn when None).
    fn sample_initial_state(&mut self, task: Option<u64>) -> [f32; 4] {
        let cell = if self.task_starts.is_empty() {
            let cells = self.layout.free_cells();
            cells[self.rng.random_range(0..cells.len())]
        } else {
            let n = self.task_starts.len();
            let index =
                task.map_or_else(|| self.rng.random_range(0..n), |t| (t % n as u64) as usize);
            self.task_starts[index]
        };
        let centre = cell_anchor(cell);
        let noise = Normal::new(0.0f32, 0.1).expect("valid normal");
        [
            centre[0] + self.rng.random_range(-0.1..0.1),
            centre[1] + self.rng.random_range(-0.1..0.1),
            noise.sample(&mut self.rng),
            noise.sample(&mut self.rng),
        ]
    }
}

impl Env for Maze2dEnv {
    fn id(&self) -> &str {
        &self.id
    }

    fn observation_dim(&self) -> usize {
        4
    }

    fn action_space(&self) -> BoxSpace {
        BoxSpace::uniform(2, -1.0, 1.0)
    }

    fn max_episode_steps(&self) -> usize {
        self.layout.max_episode_steps
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let state = self.sample_initial_state(seed);
        self.set_state(state);
        self.elapsed = 0;
        self.needs_reset = false;
        state.to_vec()
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        if self.needs_reset {
            return Err(EnvError::NotReset {
                env: self.id.clone(),
            });
        }
        let state = self.simulate(action)?;
        self.elapsed += 1;
        let truncated = self.elapsed >= self.layout.max_episode_steps;
        self.needs_reset = truncated;
        Ok(Step {
            observation: state.to_vec(),
            reward: self.reward_at([state[0], state[1]]),
            terminated: false,
            truncated,
        })
    }
}
