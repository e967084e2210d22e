//! Bellman targets over a window (Eq. 4 of the paper), for the twin critics.
//!
//! Windows are left-padded, so the last position L = K−1 always holds a real step, and a
//! trajectory's final step can only sit at L. `bootstrap[t]` is min Q'(s_t, π_EMA(window)_t).

use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

/// Which target the critics regress on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetKind {
    /// n-step over the window: y_t = Σ_{p=t}^{L−1} γ^{p−t} r_p + γ^{L−t} G_L, with
    /// G_L = r_L at a terminal step (and then y_L = r_L is trained too), else
    /// G_L = min Q'(s_L, â_L). The final reward of a trajectory reaches the critic.
    NStep,
    /// The official QT code: G_L = (1 − d_L)·min Q'(s_L, â_L) and position L never trained,
    /// so the reward of a trajectory's terminal step is dropped (in delayed-reward mode, all of
    /// it). Kept only as a named ablation.
    NStepOfficial,
    /// 1-step TD: y_t = r_t + γ·min Q'(s_{t+1}, â_{t+1}) for t < L; y_L = r_L at a terminal.
    OneStep,
}

/// Targets `[B, K]` and the weight `[B, K]` (0 or 1) of each position in the critic loss.
pub fn bellman_targets(
    kind: TargetKind,
    gamma: f32,
    rewards: Tensor<2>,
    dones: Tensor<2>,
    mask: Tensor<2>,
    bootstrap: Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    let [b, k] = rewards.dims();
    let device = rewards.device();
    let last = k - 1;
    let r_last = rewards.clone().narrow(1, last, 1);
    let d_last = dones.clone().narrow(1, last, 1);
    let q_last = bootstrap.clone().narrow(1, last, 1);
    let m_last = mask.clone().narrow(1, last, 1);
    // Positions before L take part when real; L only when it is terminal (its target is r_L).
    let earlier = mask.clone().narrow(1, 0, last);
    let terminal_weight = m_last.clone() * d_last.clone();
    match kind {
        TargetKind::NStep | TargetKind::NStepOfficial => {
            let tail = if kind == TargetKind::NStep {
                d_last.clone() * r_last + (d_last.ones_like() - d_last) * q_last
            } else {
                (d_last.ones_like() - d_last) * q_last
            };
            let discounted = rewards.matmul(discount_matrix(k, gamma, &device));
            let powers = tail_discounts(k, gamma, &device).expand([b, k]);
            let targets = discounted + powers * tail.expand([b, k]);
            let weights = if kind == TargetKind::NStep {
                Tensor::cat(vec![earlier, terminal_weight], 1)
            } else {
                Tensor::cat(vec![earlier, m_last.zeros_like()], 1)
            };
            (targets, weights)
        }
        TargetKind::OneStep => {
            let next = bootstrap.narrow(1, 1, last);
            let head = rewards.clone().narrow(1, 0, last) + next.mul_scalar(gamma);
            let targets = Tensor::cat(vec![head, r_last], 1);
            (targets, Tensor::cat(vec![earlier, terminal_weight], 1))
        }
    }
}

/// `M[p, t] = γ^{p−t}` for t ≤ p ≤ L−1, else 0: `rewards · M` sums the discounted rewards from
/// each t up to L−1.
fn discount_matrix(k: usize, gamma: f32, device: &Device) -> Tensor<2> {
    let mut m = vec![0.0f32; k * k];
    for t in 0..k {
        for p in t..k - 1 {
            m[p * k + t] = gamma.powi((p - t) as i32);
        }
    }
    Tensor::from_data(TensorData::new(m, [k, k]), device)
}

/// `γ^{L−t}` for every position t, as a `[1, K]` row.
fn tail_discounts(k: usize, gamma: f32, device: &Device) -> Tensor<2> {
    let v: Vec<f32> = (0..k).map(|t| gamma.powi((k - 1 - t) as i32)).collect();
    Tensor::from_data(TensorData::new(v, [1, k]), device)
}
