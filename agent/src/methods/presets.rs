//! Per-task hyper-parameters from the paper (Table 9) and the official code's RTG targets.

use qtbench_datasets::{Manifest, RewardRelabel};

use crate::methods::cql::CqlConfig;
use crate::methods::iql::IqlConfig;
use crate::methods::td3_bc::Td3BcConfig;

/// The task-specific part of a QT configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskHyperparameters {
    pub eta: f64,
    pub grad_norm: f64,
    pub rtg_scale: f32,
    pub rtg_targets: Vec<f32>,
    /// The dataset's rewards arrive at the episode's end: RTGs are not decremented.
    pub delayed_reward: bool,
}

/// The official code's locomotion RTG targets as fractions of D4RL's expert return
/// (hopper 3600/1800 of 3234, halfcheetah 12000/9000/6000 of 12135, walker2d 5000/4000/2500
/// of 4592), applied to this suite's own expert return.
fn locomotion_target_fractions(body: &str) -> &'static [f32] {
    match body {
        "hopper" => &[1.11, 0.56],
        "halfcheetah" => &[0.99, 0.74, 0.49],
        _ => &[1.09, 0.87, 0.54],
    }
}

/// The quick tables' η on dense-reward locomotion data (`train --preset small` keeps the
/// paper's and warns) and the small preset's critic width on the bodies, both chosen on tuning
/// seeds 100–102 at 3000 steps (the runs and the rule: docs/ablations.md#presets). The paper's
/// Table 9 η were tuned for 100k steps at paper size.
pub const SMALL_DENSE_LOCOMOTION_ETA: f64 = 0.1;
pub const SMALL_LOCOMOTION_CRITIC_HIDDEN: usize = 256;

/// Whether `manifest` is one of the locomotion bodies' datasets (not a maze).
pub fn is_locomotion(manifest: &Manifest) -> bool {
    !qtbench_envs::EnvFamily::is_maze(&manifest.env_id)
}

/// η of every delayed-reward (sparse) dataset: the paper's Table 5 sparse QT numbers are the
/// η = 0.01 column of its Table 10 (walker2d-medium-replay sparse: 78.5 at η 0.01, 8.5 at 2).
pub const SPARSE_REWARD_ETA: f64 = 0.01;

/// Paper values for the dataset of `manifest`:
/// - maze2d: η 5/5/4, grad norm 20/9/9 for umaze/medium/large, 0.01/9 for open (Table 9);
///   RTG scale 10, targets 300…20 (the official code).
/// - locomotion: Table 9's η / grad norm by body and level (random datasets, absent from the
///   paper, take the medium values); RTG scale 1000, targets scaled to the manifest's expert
///   reference return.
/// - delayed-reward data: η [`SPARSE_REWARD_ETA`] (Table 10), Table 9's grad norm.
pub fn task_hyperparameters(manifest: &Manifest) -> TaskHyperparameters {
    let hyper = dense_task_hyperparameters(manifest);
    if hyper.delayed_reward {
        return TaskHyperparameters {
            eta: SPARSE_REWARD_ETA,
            ..hyper
        };
    }
    hyper
}

fn dense_task_hyperparameters(manifest: &Manifest) -> TaskHyperparameters {
    let dataset = manifest.dataset.as_str();
    let delayed_reward =
        manifest.reward_relabel == RewardRelabel::Delayed || manifest.env_id.ends_with("-delayed");
    if let Some(body) = ["hopper", "halfcheetah", "walker2d"]
        .into_iter()
        .find(|b| dataset.starts_with(&format!("{b}-like-")))
    {
        let level = if dataset.contains("medium-expert") {
            "medium-expert"
        } else if dataset.contains("medium-replay") {
            "medium-replay"
        } else {
            "medium"
        };
        let (eta, grad_norm) = match (body, level) {
            ("halfcheetah", "medium-expert") => (2.5, 15.0),
            ("halfcheetah", _) => (5.0, 15.0),
            ("hopper", "medium-replay") => (3.0, 9.0),
            ("hopper", _) => (1.0, 9.0),
            _ => (2.0, 5.0),
        };
        let expert = manifest.reference_scores.expert as f32;
        return TaskHyperparameters {
            eta,
            grad_norm,
            rtg_scale: 1000.0,
            rtg_targets: locomotion_target_fractions(body)
                .iter()
                .map(|f| f * expert)
                .collect(),
            delayed_reward,
        };
    }
    let (eta, grad_norm) = if dataset.contains("umaze") {
        (5.0, 20.0)
    } else if dataset.contains("medium") {
        (5.0, 9.0)
    } else if dataset.contains("large") {
        (4.0, 9.0)
    } else {
        (0.01, 9.0)
    };
    TaskHyperparameters {
        eta,
        grad_norm,
        rtg_scale: 10.0,
        rtg_targets: vec![300.0, 200.0, 150.0, 100.0, 50.0, 20.0],
        delayed_reward,
    }
}

/// IQL's configuration for the dataset of `manifest`: CORL's configs by body and data kind
/// (maze2d and most locomotion: the Gaussian actor, τ′ 5e-3; hopper medium and medium-replay:
/// the deterministic actor, normalised rewards, τ′ 1e-3; hopper medium-expert: β 6 and the
/// expectile 0.5), and in delayed-reward data every episode end as terminal.
pub fn iql_hyperparameters(manifest: &Manifest) -> IqlConfig {
    let delayed = dense_task_hyperparameters(manifest).delayed_reward;
    let config = IqlConfig::new().with_delayed_reward(delayed);
    let id = manifest.dataset.as_str();
    if !id.starts_with("hopper") {
        config
    } else if id.contains("-medium-expert") {
        config.with_beta(6.0).with_expectile(0.5)
    } else {
        config
            .with_deterministic(true)
            .with_normalize_reward(true)
            .with_tau(0.001)
    }
}

/// TD3+BC's configuration for the dataset of `manifest`: CORL's defaults (its maze2d and
/// locomotion configs keep them), and in delayed-reward data every episode end as terminal.
pub fn td3bc_hyperparameters(manifest: &Manifest) -> Td3BcConfig {
    let delayed = dense_task_hyperparameters(manifest).delayed_reward;
    Td3BcConfig::new().with_delayed_reward(delayed)
}

/// CQL's configuration for the dataset of `manifest`: CORL's defaults, its maze2d configs'
/// Lagrange version (α 10, action gap 5) on maze2d, and in delayed-reward data every episode
/// end as terminal.
pub fn cql_hyperparameters(manifest: &Manifest) -> CqlConfig {
    let delayed = dense_task_hyperparameters(manifest).delayed_reward;
    let config = if qtbench_envs::EnvFamily::is_maze(&manifest.env_id) {
        CqlConfig::for_maze2d()
    } else {
        CqlConfig::new()
    };
    config.with_delayed_reward(delayed)
}
