//! Native environments for qtbench on rapier3d.
//!
//! Every environment implements the Gymnasium-shaped [`Env`] trait and is built by id through
//! the [`registry`]. This crate knows nothing about learning.

pub mod delayed;
pub mod env;
pub mod family;
pub mod locomotion;
pub mod maze2d;
pub mod registry;
#[cfg(feature = "rerun")]
pub mod rerun_scene;

pub use delayed::DelayedReward;
pub use env::{BoxSpace, Env, EnvError, Step};
pub use family::{EnvFamily, MAZE2D_PREFIX};
pub use registry::{base_ids, ids, make, make_locomotion, make_maze2d, spec, EnvSpec};
