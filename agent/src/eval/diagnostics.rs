//! What the critic believes against what the data did, on a fixed set of dataset windows.
//!
//! A QT policy climbs its critic: where the critic over-estimates the policy's own actions,
//! the Q term pulls the policy away from the data towards actions nobody tried. These numbers
//! show it while training runs: Q at the data's actions against the behaviour's discounted
//! Monte-Carlo return (over-estimation, and whether Q ranks states as the returns do), Q at the
//! policy's actions and at the zero action against Q at the data's, and how far the policy's
//! actions are from the data's.

use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::data::batch_tensors::BatchTensors;
use crate::data::sampler::{WindowBatch, WindowSampler};
use crate::nets::critic::TwinCritic;
use crate::nets::ctp::Ctp;
use crate::nets::deterministic_actor::StatePolicy;

/// Means over the real steps of the probe windows. Q is the min of the two critics given; without
/// critics (DT, BC) every Q field is NaN (null in JSON) and the action gap is still measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CriticReport {
    /// Real steps the means are over.
    pub positions: usize,
    /// min-Q at the dataset's actions.
    pub q_data: f64,
    /// min-Q at the policy's actions (no dropout), each conditioned on its window's prefix.
    pub q_policy: f64,
    /// min-Q at the zero action (a parked or idle controller).
    pub q_zero: f64,
    /// The behaviour's discounted return Σ γ^{j−t} r_j to the end of its trajectory.
    pub mc_return: f64,
    /// mean(Q_data − MC) over steps of trajectories that end in a terminal state, where the
    /// Monte-Carlo return is the behaviour's true value (a time-limit cut makes it a lower
    /// bound, so those are left out); 0 positions give NaN.
    pub overestimate_terminal: f64,
    /// Pearson correlation of Q_data with the Monte-Carlo return over all probe steps.
    pub q_mc_correlation: f64,
    /// Root-mean-square distance between the policy's and the data's actions (per dimension).
    pub action_rms_gap: f64,
}

/// Fixed dataset windows with the behaviour's Monte-Carlo return at every step: built once per
/// run (a pass over the whole dataset), then reported on at every evaluation.
pub struct CriticProbe {
    batch: WindowBatch,
    /// Discounted Monte-Carlo return at every window position (NaN on padding).
    mc: Vec<f64>,
    /// Whether the position's trajectory ends terminally, where MC is the behaviour's value.
    exact: Vec<bool>,
}

impl CriticProbe {
    /// `windows` windows drawn with `seed` as the sampler draws training windows (the same
    /// windows for the same seed, so reports along a run and across runs are comparable).
    pub fn new(sampler: &WindowSampler, gamma: f32, windows: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let starts = sampler.draw_starts(&mut rng, windows);
        let batch = sampler.windows(&starts);
        let returns = sampler.discounted_returns(gamma);
        let k = batch.context;
        let mut mc = vec![f64::NAN; windows * k];
        let mut exact = vec![false; windows * k];
        for (row, &(traj, offset)) in starts.iter().enumerate() {
            let (span, pad) = sampler.window_span(traj, offset);
            for (j, t) in span.enumerate() {
                mc[row * k + pad + j] = returns[t] as f64;
                exact[row * k + pad + j] = sampler.ends_terminal(traj);
            }
        }
        Self { batch, mc, exact }
    }

    /// The report for `policy` and `critic` (none for DT and BC) on the probe's windows.
    pub fn report(
        &self,
        policy: &Ctp,
        critic: Option<&TwinCritic>,
        device: &Device,
    ) -> CriticReport {
        let tensors = BatchTensors::new(&self.batch, device);
        let rows = self.batch.batch * self.batch.context;
        let policy_actions = tensors
            .predict_with(policy)
            .reshape([rows, self.batch.action_dim]);
        self.summarise(&tensors, policy_actions, critic, device)
    }

    /// The report for a policy that acts on the state alone (CQL's and TD3+BC's actors, by
    /// their evaluation action), on the same windows: each position is one state.
    pub fn report_state_policy(
        &self,
        actor: &impl StatePolicy,
        critic: &TwinCritic,
        device: &Device,
    ) -> CriticReport {
        let tensors = BatchTensors::new(&self.batch, device);
        let rows = self.batch.batch * self.batch.context;
        let states = tensors.states.clone().reshape([rows, self.batch.state_dim]);
        let policy_actions = actor.act(states);
        self.summarise(&tensors, policy_actions, Some(critic), device)
    }

    fn summarise(
        &self,
        tensors: &BatchTensors,
        policy_actions: Tensor<2>,
        critic: Option<&TwinCritic>,
        device: &Device,
    ) -> CriticReport {
        let (batch, mc, exact) = (&self.batch, &self.mc, &self.exact);
        let (windows, k, s, a) = (
            batch.batch,
            batch.context,
            batch.state_dim,
            batch.action_dim,
        );
        let states = tensors.states.clone().reshape([windows * k, s]);
        let min_q = |actions: Tensor<2>| -> Vec<f64> {
            match critic {
                Some(critic) => critic
                    .min_q(states.clone(), actions)
                    .into_data()
                    .try_to_vec::<f32>()
                    .expect("f32 Q values")
                    .into_iter()
                    .map(f64::from)
                    .collect(),
                None => vec![f64::NAN; windows * k],
            }
        };
        let data_actions = tensors.actions.clone().reshape([windows * k, a]);
        let zero = Tensor::<2>::from_data(
            TensorData::new(vec![0.0f32; windows * k * a], [windows * k, a]),
            device,
        );
        let q_data = min_q(data_actions.clone());
        let q_policy = min_q(policy_actions.clone());
        let q_zero = min_q(zero);
        let gap: Vec<f32> = (policy_actions - data_actions)
            .square()
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 actions");

        let real: Vec<usize> = (0..windows * k).filter(|&i| batch.mask[i] > 0.5).collect();
        let n = real.len().max(1) as f64;
        let mean = |v: &dyn Fn(usize) -> f64| real.iter().map(|&i| v(i)).sum::<f64>() / n;
        let (mq, mm) = (mean(&|i| q_data[i]), mean(&|i| mc[i]));
        let cov = mean(&|i| (q_data[i] - mq) * (mc[i] - mm));
        let (vq, vm) = (
            mean(&|i| (q_data[i] - mq).powi(2)),
            mean(&|i| (mc[i] - mm).powi(2)),
        );
        let terminal: Vec<usize> = real.iter().copied().filter(|&i| exact[i]).collect();
        let overestimate_terminal = if terminal.is_empty() {
            f64::NAN
        } else {
            terminal.iter().map(|&i| q_data[i] - mc[i]).sum::<f64>() / terminal.len() as f64
        };
        CriticReport {
            positions: real.len(),
            q_data: mq,
            q_policy: mean(&|i| q_policy[i]),
            q_zero: mean(&|i| q_zero[i]),
            mc_return: mm,
            overestimate_terminal,
            q_mc_correlation: cov / (vq * vm).sqrt().max(f64::MIN_POSITIVE),
            action_rms_gap: (mean(&|i| {
                gap[i * a..(i + 1) * a]
                    .iter()
                    .map(|&g| g as f64)
                    .sum::<f64>()
                    / a as f64
            }))
            .sqrt(),
        }
    }
}
