//! Linear policies on normalised observations, the policy class of Augmented Random Search.

use serde::{Deserialize, Serialize};

/// Running mean and variance of observations (Welford, in f64), ARS V2's state filter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningStat {
    pub count: f64,
    pub mean: Vec<f64>,
    /// Sum of squared deviations from the mean.
    pub m2: Vec<f64>,
}

impl RunningStat {
    pub fn new(dim: usize) -> Self {
        Self {
            count: 0.0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
        }
    }

    pub fn push(&mut self, x: &[f32]) {
        self.count += 1.0;
        for (i, &v) in x.iter().enumerate() {
            let v = f64::from(v);
            let delta = v - self.mean[i];
            self.mean[i] += delta / self.count;
            self.m2[i] += delta * (v - self.mean[i]);
        }
    }

    /// Combines another set of samples (Chan et al.), so that workers can be merged in order.
    pub fn merge(&mut self, other: &RunningStat) {
        if other.count == 0.0 {
            return;
        }
        let n = self.count + other.count;
        for i in 0..self.mean.len() {
            let delta = other.mean[i] - self.mean[i];
            self.m2[i] += other.m2[i] + delta * delta * self.count * other.count / n;
            self.mean[i] += delta * other.count / n;
        }
        self.count = n;
    }

    /// Standard deviation per dimension, floored so near-constant coordinates are not blown up.
    pub fn std(&self, floor: f64) -> Vec<f64> {
        self.m2
            .iter()
            .map(|m2| {
                if self.count > 1.0 {
                    (m2 / (self.count - 1.0)).sqrt().max(floor)
                } else {
                    1.0
                }
            })
            .collect()
    }
}

/// `a = clip(M · (s − μ) / σ, −1, 1)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearPolicy {
    pub observation_dim: usize,
    pub action_dim: usize,
    /// `[action_dim × observation_dim]`, row-major.
    pub weights: Vec<f32>,
    pub obs_mean: Vec<f32>,
    pub obs_std: Vec<f32>,
}

impl LinearPolicy {
    /// The zero policy with identity normalisation.
    pub fn zeros(observation_dim: usize, action_dim: usize) -> Self {
        Self {
            observation_dim,
            action_dim,
            weights: vec![0.0; observation_dim * action_dim],
            obs_mean: vec![0.0; observation_dim],
            obs_std: vec![1.0; observation_dim],
        }
    }

    /// The same normalisation with other weights.
    pub fn with_weights(&self, weights: Vec<f32>) -> Self {
        assert_eq!(weights.len(), self.weights.len());
        Self {
            weights,
            ..self.clone()
        }
    }

    pub fn act(&self, observation: &[f32]) -> Vec<f32> {
        assert_eq!(
            observation.len(),
            self.observation_dim,
            "observation length"
        );
        let normalised: Vec<f32> = observation
            .iter()
            .zip(self.obs_mean.iter().zip(&self.obs_std))
            .map(|(x, (m, s))| (x - m) / s)
            .collect();
        self.weights
            .chunks_exact(self.observation_dim)
            .map(|row| {
                row.iter()
                    .zip(&normalised)
                    .map(|(w, x)| w * x)
                    .sum::<f32>()
                    .clamp(-1.0, 1.0)
            })
            .collect()
    }
}
