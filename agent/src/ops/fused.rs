//! Whether the fused host kernels run (the default) or the burn tensor ops they replace.
//!
//! The fused kernels ([`crate::ops::mish::mish`], [`crate::ops::layer_norm::LayerNorm`])
//! compute what burn's ops compute, up to rounding; turning them off gives the baseline they
//! are measured against (`bench train --compare-kernels`, a child process per side).

use std::sync::atomic::{AtomicBool, Ordering};

static FUSED: AtomicBool = AtomicBool::new(true);

/// Turns the fused host kernels on (the default) or off for this whole process.
pub fn set_fused_kernels(on: bool) {
    FUSED.store(on, Ordering::Relaxed);
}

/// Whether the fused host kernels are on.
pub fn fused_kernels() -> bool {
    FUSED.load(Ordering::Relaxed)
}
