//! The threads that run the tensor kernels flush subnormal floats to zero; other threads, and
//! tensor threads started with `QTBENCH_KEEP_DENORMALS=1`, keep IEEE behaviour. One test in
//! this binary, so setting the variable races with nothing.

mod common;

use burn::tensor::Device;
use common::subnormal_product;
use qtbench_agent::denormals::{this_thread_flushes_denormals, KEEP_DENORMALS_VAR};
use qtbench_agent::on_tensor_threads;
use qtbench_agent::threads::SidePools;

#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
#[test]
fn tensor_threads_flush_denormals_and_other_threads_do_not() {
    assert!(
        std::env::var_os(KEEP_DENORMALS_VAR).is_none(),
        "unset {KEEP_DENORMALS_VAR} to run this test"
    );
    // A fresh thread has the default floating-point environment: the check is not vacuous.
    let plain = std::thread::spawn(this_thread_flushes_denormals)
        .join()
        .unwrap();
    assert!(!plain, "a plain thread already flushes subnormals");

    assert!(on_tensor_threads(this_thread_flushes_denormals));
    // rayon's tasks inside the pool (the kernels' own splits) run on its threads too.
    let (a, b) = on_tensor_threads(|| {
        rayon::join(this_thread_flushes_denormals, this_thread_flushes_denormals)
    });
    assert!(a && b);
    // The critic pair's side pools (or, on one thread, the tensor thread itself).
    let (a, b) = on_tensor_threads(|| {
        SidePools::new().join(this_thread_flushes_denormals, this_thread_flushes_denormals)
    });
    assert!(a && b);

    // The tensor kernels themselves: a subnormal product is kept outside and flushed inside.
    let device = Device::flex();
    let outside = std::thread::spawn({
        let device = device.clone();
        move || subnormal_product(&device)
    })
    .join()
    .unwrap();
    assert!(
        outside.iter().all(|&x| x == f32::MIN_POSITIVE / 2.0),
        "{:?}",
        &outside[..4]
    );
    let inside = on_tensor_threads(|| subnormal_product(&device));
    assert!(inside.iter().all(|&x| x == 0.0), "{:?}", &inside[..4]);

    // Asked to keep them, a new pool's threads keep IEEE subnormals.
    std::env::set_var(KEEP_DENORMALS_VAR, "1");
    assert!(!on_tensor_threads(this_thread_flushes_denormals));
    let kept = on_tensor_threads(|| subnormal_product(&device));
    assert_eq!(kept, outside);
}
