//! burn's device generator, shared by everything in the process that draws from it.
//!
//! Parameter initialisation (and, off the host, dropout masks) draws from the backend's
//! process-wide generator: two trainers in one process, or tests running side by side, would
//! interleave their draws. Whoever reseeds it holds [`lock`] until its last draw, so every run
//! stays reproducible from its seed.

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;

static DEVICE_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Exclusive use of the device generator until the guard drops.
pub(crate) fn lock() -> std::sync::MutexGuard<'static, ()> {
    DEVICE_RNG
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Draws every lazily initialised parameter of `module` now (burn initialises a parameter at
/// its first use), so the draws happen while the caller holds [`lock`].
pub(crate) fn initialize_now<M: Module>(module: &M) {
    struct Touch;
    impl ModuleVisitor for Touch {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    module.visit(&mut Touch);
}
