//! K-step training windows over a dataset, in the Decision Transformer layout.
//!
//! Trajectories are drawn with probability proportional to their length, a start uniformly
//! inside the trajectory, and up to K steps from there; shorter windows (near a trajectory's
//! end) are left-padded, so the final step of a trajectory always sits at the last position.

use std::ops::Range;

use qtbench_datasets::{Dataset, Transitions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Per-dimension statistics used to normalise states; the policy, the critics and evaluation
/// all see states through the same normalisation.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StateNormalizer {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl StateNormalizer {
    /// Mean and standard deviation (+1e-6, as DT) of the dataset's observations.
    pub fn from_transitions(data: &Transitions) -> Self {
        let d = data.observation_dim;
        let n = data.len().max(1) as f64;
        let mut mean = vec![0.0f64; d];
        for row in data.observations.chunks(d) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += *v as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0.0f64; d];
        for row in data.observations.chunks(d) {
            for ((s, v), m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (*v as f64 - m).powi(2);
            }
        }
        Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: var
                .iter()
                .map(|&s| ((s / n).sqrt() + 1e-6) as f32)
                .collect(),
        }
    }

    pub fn normalize_into(&self, state: &[f32], out: &mut [f32]) {
        for i in 0..state.len() {
            out[i] = (state[i] - self.mean[i]) / self.std[i];
        }
    }
}

/// A batch of windows, flat and row-major: `[batch, context, …]`.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowBatch {
    pub batch: usize,
    pub context: usize,
    pub state_dim: usize,
    pub action_dim: usize,
    /// Normalised states `[B, K, S]`.
    pub states: Vec<f32>,
    /// Dataset actions `[B, K, A]`.
    pub actions: Vec<f32>,
    /// Raw rewards `[B, K]` (targets use them unscaled).
    pub rewards: Vec<f32>,
    /// Returns-to-go divided by the RTG scale `[B, K]`.
    pub returns_to_go: Vec<f32>,
    /// Step index within the trajectory `[B, K]`, clamped to the embedding table.
    pub timesteps: Vec<i64>,
    /// 1 where the window's step ends the trajectory in a terminal state: no bootstrap
    /// beyond it `[B, K]`.
    pub dones: Vec<f32>,
    /// 1 for real steps, 0 for left padding `[B, K]`.
    pub mask: Vec<f32>,
}

impl WindowBatch {
    /// The batch cut into `parts` consecutive slices of windows (as equal as possible; fewer
    /// when the batch is smaller than `parts`).
    pub fn split(&self, parts: usize) -> Vec<WindowBatch> {
        let parts = parts.clamp(1, self.batch.max(1));
        let k = self.context;
        let mut slices = Vec::with_capacity(parts);
        let mut start = 0;
        for i in 0..parts {
            let len = self.batch / parts + usize::from(i < self.batch % parts);
            let rows =
                |v: &[f32], width: usize| v[start * k * width..(start + len) * k * width].to_vec();
            slices.push(WindowBatch {
                batch: len,
                context: k,
                state_dim: self.state_dim,
                action_dim: self.action_dim,
                states: rows(&self.states, self.state_dim),
                actions: rows(&self.actions, self.action_dim),
                rewards: rows(&self.rewards, 1),
                returns_to_go: rows(&self.returns_to_go, 1),
                timesteps: self.timesteps[start * k..(start + len) * k].to_vec(),
                dones: rows(&self.dones, 1),
                mask: rows(&self.mask, 1),
            });
            start += len;
        }
        slices
    }
}

/// Everything the sampler needs to know, besides the data.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplerConfig {
    /// Window length K.
    pub context: usize,
    /// Returns-to-go are divided by this (maze2d 10, locomotion 1000 in QT).
    pub rtg_scale: f32,
    /// Largest timestep the policy's embedding table holds; later steps are clamped.
    pub max_timestep: usize,
    /// Treat a time-limit cut as terminal (no bootstrap, and the step's reward is the target's
    /// last term). Off for dense rewards: the state after a timeout is not terminal. On for
    /// delayed-reward data, where the episode's whole return sits on its last step, timeout or
    /// not, and no reward follows it.
    pub timeouts_are_terminal: bool,
}

/// `count` starts `(trajectory, offset)`: a transition drawn uniformly (so trajectories come
/// ∝ length, from their cumulative lengths), then an offset uniform within its trajectory.
fn draw_starts(
    cumulative: &[usize],
    trajectories: &[Range<usize>],
    rng: &mut impl Rng,
    count: usize,
) -> Vec<(usize, usize)> {
    let total = *cumulative.last().expect("dataset has trajectories");
    (0..count)
        .map(|_| {
            let x = rng.random_range(0..total);
            let traj = cumulative.partition_point(|&c| c <= x);
            (traj, rng.random_range(0..trajectories[traj].len()))
        })
        .collect()
}

/// Samples [`WindowBatch`]es from a dataset's trajectories.
#[derive(Debug, Clone)]
pub struct WindowSampler {
    config: SamplerConfig,
    normalizer: StateNormalizer,
    trajectories: Vec<Range<usize>>,
    /// Cumulative trajectory lengths, for sampling ∝ length.
    cumulative: Vec<usize>,
    /// Undiscounted return-to-go of every transition within its trajectory.
    rtg: Vec<f32>,
    /// Whether each trajectory ends in a state that must not be bootstrapped from.
    ends_terminal: Vec<bool>,
    /// QDT's relabelled returns-to-go, when the windows take them (see [`Self::windows`]).
    relabelled: Option<Vec<f32>>,
    observations: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    state_dim: usize,
    action_dim: usize,
    rng: ChaCha8Rng,
}

impl WindowSampler {
    /// A sampler over the dataset's trajectories under the split its manifest names.
    pub fn new(dataset: &Dataset, config: SamplerConfig, seed: u64) -> Self {
        Self::from_transitions(&dataset.transitions, dataset.trajectories(), config, seed)
    }

    pub fn from_transitions(
        data: &Transitions,
        trajectories: Vec<Range<usize>>,
        config: SamplerConfig,
        seed: u64,
    ) -> Self {
        let mut rtg = vec![0.0f32; data.len()];
        let mut cumulative = Vec::with_capacity(trajectories.len());
        let mut ends_terminal = Vec::with_capacity(trajectories.len());
        let mut total = 0;
        for range in &trajectories {
            let mut acc = 0.0f64;
            for t in range.clone().rev() {
                acc += data.rewards[t] as f64;
                rtg[t] = acc as f32;
            }
            total += range.len();
            cumulative.push(total);
            let last = range.end - 1;
            ends_terminal.push(
                data.terminals[last] || (config.timeouts_are_terminal && data.timeouts[last]),
            );
        }
        Self {
            normalizer: StateNormalizer::from_transitions(data),
            config,
            trajectories,
            cumulative,
            rtg,
            ends_terminal,
            relabelled: None,
            observations: data.observations.clone(),
            actions: data.actions.clone(),
            rewards: data.rewards.clone(),
            state_dim: data.observation_dim,
            action_dim: data.action_dim,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    pub fn normalizer(&self) -> &StateNormalizer {
        &self.normalizer
    }

    pub fn config(&self) -> &SamplerConfig {
        &self.config
    }

    pub fn trajectories(&self) -> &[Range<usize>] {
        &self.trajectories
    }

    /// Undiscounted return-to-go at every transition.
    pub fn returns_to_go(&self) -> &[f32] {
        &self.rtg
    }

    /// Windows take QDT's relabelled returns-to-go `rtg` (one per transition, unscaled) at
    /// their last real step; earlier steps stay consistent with the true rewards from there,
    /// rtg_j = r_j + rtg_{j+1} (Yamagata et al. 2023).
    pub fn with_relabelled_returns(mut self, rtg: Vec<f32>) -> Self {
        assert_eq!(
            rtg.len(),
            self.rtg.len(),
            "one relabelled return per transition"
        );
        self.relabelled = Some(rtg);
        self
    }

    /// Restarts the sampler's generator from `seed`.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// `batch` windows drawn with the sampler's generator.
    pub fn sample(&mut self, batch: usize) -> WindowBatch {
        let picks = draw_starts(&self.cumulative, &self.trajectories, &mut self.rng, batch);
        self.windows(&picks)
    }

    /// `count` window starts `(trajectory, offset)` drawn with `rng` as [`Self::sample`] draws
    /// them: trajectories ∝ length, offsets uniform.
    pub fn draw_starts(&self, rng: &mut impl Rng, count: usize) -> Vec<(usize, usize)> {
        draw_starts(&self.cumulative, &self.trajectories, rng, count)
    }

    /// The transitions a window starting at `(trajectory, offset)` holds, and how many padding
    /// steps precede them: the window's position `pad + j` holds transition `span.start + j`.
    pub fn window_span(&self, traj: usize, offset: usize) -> (Range<usize>, usize) {
        let range = &self.trajectories[traj];
        let start = range.start + offset;
        let end = (start + self.config.context).min(range.end);
        (start..end, self.config.context - (end - start))
    }

    /// The discounted Monte-Carlo return Σ_{j≥t} γ^{j−t} r_j of every transition to the end of
    /// its trajectory: the behaviour's value where the trajectory ends in a terminal state, a
    /// lower bound where a time limit cut it.
    pub fn discounted_returns(&self, gamma: f32) -> Vec<f32> {
        let mut out = vec![0.0f32; self.rewards.len()];
        for range in &self.trajectories {
            let mut acc = 0.0f64;
            for t in range.clone().rev() {
                acc = self.rewards[t] as f64 + gamma as f64 * acc;
                out[t] = acc as f32;
            }
        }
        out
    }

    /// Whether trajectory `traj` ends in a state the targets do not bootstrap from.
    pub fn ends_terminal(&self, traj: usize) -> bool {
        self.ends_terminal[traj]
    }

    /// The windows starting at `(trajectory, offset)` pairs; deterministic, for tests.
    pub fn windows(&self, picks: &[(usize, usize)]) -> WindowBatch {
        let (k, s, a) = (self.config.context, self.state_dim, self.action_dim);
        let b = picks.len();
        let mut out = WindowBatch {
            batch: b,
            context: k,
            state_dim: s,
            action_dim: a,
            states: vec![0.0; b * k * s],
            actions: vec![0.0; b * k * a],
            rewards: vec![0.0; b * k],
            returns_to_go: vec![0.0; b * k],
            timesteps: vec![0; b * k],
            dones: vec![0.0; b * k],
            mask: vec![0.0; b * k],
        };
        for (row, &(traj, offset)) in picks.iter().enumerate() {
            let range = &self.trajectories[traj];
            let (span, pad) = self.window_span(traj, offset);
            // The true return-to-go shifted so the last step takes the relabelled one: every
            // step keeps rtg_j − rtg_{j+1} = r_j.
            let shift = match &self.relabelled {
                Some(relabelled) => relabelled[span.end - 1] - self.rtg[span.end - 1],
                None => 0.0,
            };
            for (j, t) in span.enumerate() {
                let pos = row * k + pad + j;
                self.normalizer.normalize_into(
                    &self.observations[t * s..(t + 1) * s],
                    &mut out.states[pos * s..(pos + 1) * s],
                );
                out.actions[pos * a..(pos + 1) * a]
                    .copy_from_slice(&self.actions[t * a..(t + 1) * a]);
                out.rewards[pos] = self.rewards[t];
                out.returns_to_go[pos] = (self.rtg[t] + shift) / self.config.rtg_scale;
                out.timesteps[pos] = (t - range.start).min(self.config.max_timestep - 1) as i64;
                out.mask[pos] = 1.0;
                if t + 1 == range.end && self.ends_terminal[traj] {
                    out.dones[pos] = 1.0;
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_trajectories() -> (Transitions, Vec<Range<usize>>) {
        let mut data = Transitions::new(1, 1);
        for t in 0..7 {
            data.observations.push(t as f32);
            data.next_observations.push(t as f32 + 1.0);
            data.actions.push(t as f32 / 10.0);
            data.rewards.push(1.0 + t as f32);
            data.terminals.push(t == 6);
            data.timeouts.push(t == 2);
            data.goal_switches.push(false);
        }
        (data, vec![0..3, 3..7])
    }

    fn config(k: usize) -> SamplerConfig {
        SamplerConfig {
            context: k,
            rtg_scale: 2.0,
            max_timestep: 100,
            timeouts_are_terminal: false,
        }
    }

    #[test]
    fn windows_are_left_padded_with_rtg_timesteps_and_terminal_flags() {
        let (data, trajs) = two_trajectories();
        let sampler = WindowSampler::from_transitions(&data, trajs, config(3), 0);
        // Second trajectory (steps 3..7, rewards 4,5,6,7), starting at its third step: 2 real
        // steps, one pad.
        let w = sampler.windows(&[(1, 2)]);
        assert_eq!(w.mask, vec![0.0, 1.0, 1.0]);
        assert_eq!(w.rewards, vec![0.0, 6.0, 7.0]);
        assert_eq!(w.returns_to_go, vec![0.0, 13.0 / 2.0, 7.0 / 2.0]);
        assert_eq!(w.timesteps, vec![0, 2, 3]);
        assert_eq!(w.dones, vec![0.0, 0.0, 1.0], "step 6 is terminal");
        assert_eq!(w.actions, vec![0.0, 0.5, 0.6]);
        let n = sampler.normalizer();
        assert!((w.states[1] - (5.0 - n.mean[0]) / n.std[0]).abs() < 1e-6);
        // A full window in the first trajectory, which ends in a timeout: no terminal flag.
        let w = sampler.windows(&[(0, 0)]);
        assert_eq!(w.mask, vec![1.0; 3]);
        assert_eq!(w.returns_to_go, vec![3.0, 2.5, 1.5]);
        assert_eq!(w.dones, vec![0.0; 3]);
        let terminal_timeouts = SamplerConfig {
            timeouts_are_terminal: true,
            ..config(3)
        };
        let (data, trajs) = two_trajectories();
        let sampler = WindowSampler::from_transitions(&data, trajs, terminal_timeouts, 0);
        assert_eq!(sampler.windows(&[(0, 0)]).dones, vec![0.0, 0.0, 1.0]);
    }

    #[test]
    fn sampling_is_seeded_and_proportional_to_length() {
        let (data, trajs) = two_trajectories();
        let mut a = WindowSampler::from_transitions(&data, trajs.clone(), config(2), 9);
        let mut b = WindowSampler::from_transitions(&data, trajs, config(2), 9);
        assert_eq!(a.sample(16), b.sample(16));
        // Trajectory 1 (4 steps) is drawn about 4/7 of the time: its rewards are ≥ 4.
        let batch = a.sample(7000);
        let long = (0..7000)
            .filter(|r| batch.rewards[r * 2 + 1] >= 4.0)
            .count();
        assert!((3700..4300).contains(&long), "{long}");
    }
}
