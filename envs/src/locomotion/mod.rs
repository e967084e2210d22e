//! Locomotion-like planar bodies (hopper, walker2d, half-cheetah) on rapier3d, shaped like
//! Gymnasium's MuJoCo tasks.

pub mod body;
pub mod halfcheetah;
pub mod hopper;
pub mod morphology;
pub mod task;
pub mod walker2d;

pub use body::{PhysicsSettings, PlanarBody};
pub use morphology::{Capsule, Hinge, Link, Morphology, PlanarPose};
pub use task::{Healthy, LocomotionEnv, LocomotionTask, ResetNoise, RewardTerms};

/// Ids of the locomotion tasks, in a stable order.
pub const LOCOMOTION_IDS: [&str; 3] = ["hopper-like-v0", "halfcheetah-like-v0", "walker2d-like-v0"];

/// The task behind a locomotion id.
pub fn task(id: &str) -> Option<LocomotionTask> {
    match id {
        "hopper-like-v0" => Some(hopper::task()),
        "halfcheetah-like-v0" => Some(halfcheetah::task()),
        "walker2d-like-v0" => Some(walker2d::task()),
        _ => None,
    }
}
