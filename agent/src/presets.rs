//! Per-task hyper-parameters from the paper (Table 9) and the official code's RTG targets.

/// The task-specific part of a QT configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskHyperparameters {
    pub eta: f64,
    pub grad_norm: f64,
    pub rtg_scale: f32,
    pub rtg_targets: Vec<f32>,
}

/// Paper values for the env family of `env_id` (maze2d: η 5/5/4, grad norm 20/9/9 for
/// umaze/medium/large, 0.01/9 for open; RTG scale 10, targets 300…20).
pub fn task_hyperparameters(env_id: &str) -> TaskHyperparameters {
    let (eta, grad_norm) = if env_id.contains("umaze") {
        (5.0, 20.0)
    } else if env_id.contains("medium") {
        (5.0, 9.0)
    } else if env_id.contains("large") {
        (4.0, 9.0)
    } else {
        (0.01, 9.0)
    };
    TaskHyperparameters {
        eta,
        grad_norm,
        rtg_scale: 10.0,
        rtg_targets: vec![300.0, 200.0, 150.0, 100.0, 50.0, 20.0],
    }
}
