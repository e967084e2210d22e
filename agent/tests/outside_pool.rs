//! `outside_tensor_threads`, the baseline of `bench train --outside-pool`: it differs from
//! `on_tensor_threads` in where the kernels run, not in how they round, so the calling thread
//! and rayon's global pool flush subnormals too. A binary of its own: it builds rayon's global
//! pool, which `tests/denormals.rs` needs left as rayon makes it.

mod common;

use burn::tensor::Device;
use common::subnormal_product;
use qtbench_agent::denormals::{this_thread_flushes_denormals, KEEP_DENORMALS_VAR};
use qtbench_agent::outside_tensor_threads;

#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
#[test]
fn outside_the_pool_the_caller_and_the_global_pool_flush_subnormals() {
    assert!(
        std::env::var_os(KEEP_DENORMALS_VAR).is_none(),
        "unset {KEEP_DENORMALS_VAR} to run this test"
    );
    let (caller, workers, product) = std::thread::spawn(|| {
        // A fresh thread does not flush: the check is not vacuous.
        assert!(!this_thread_flushes_denormals());
        outside_tensor_threads(|| {
            (
                this_thread_flushes_denormals(),
                rayon::broadcast(|_| this_thread_flushes_denormals()),
                subnormal_product(&Device::flex()),
            )
        })
    })
    .join()
    .unwrap();
    assert!(caller, "the calling thread keeps subnormals");
    assert!(workers.iter().all(|&w| w), "global pool: {workers:?}");
    assert!(product.iter().all(|&x| x == 0.0), "{:?}", &product[..4]);
}
