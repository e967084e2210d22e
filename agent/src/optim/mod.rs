//! Optimisation pieces every trainer shares: Adam's fused update, global-norm clipping,
//! gradient sums over batch slices, and target-network averaging. Built on [`crate::ops`] and
//! [`crate::runtime`].

pub mod fused_adam;
pub mod grad_clip;
pub mod grad_sum;
pub mod soft_update;
