//! `bench kernels`: each fused host kernel beside the burn ops it replaces, interleaved in one
//! process (the same data, the same threads, alternating calls), two rounds.

use std::hint::black_box;
use std::time::Instant;

use anyhow::Result;
use burn::tensor::{Device, Tensor, TensorData};
use qtbench_agent::critic::{mish, mish_by_tensor_ops};

/// Rounds of the interleaved comparison (the VMs drift within minutes; a round's ratio is its own).
const ROUNDS: usize = 2;

/// Milliseconds per call of `f` on `x`, the mean over `calls` (at least 1) after two warm-up
/// calls.
fn ms_per_call(calls: usize, x: &Tensor<2>, f: fn(Tensor<2>) -> Tensor<2>) -> f64 {
    for _ in 0..2 {
        black_box(f(x.clone()));
    }
    let start = Instant::now();
    for _ in 0..calls {
        black_box(f(x.clone()));
    }
    start.elapsed().as_secs_f64() * 1e3 / calls as f64
}

pub(crate) fn bench_kernels(calls: usize, rows: usize, cols: usize) -> Result<()> {
    anyhow::ensure!(
        calls >= 1 && rows >= 1 && cols >= 1,
        "calls, rows and cols must be at least 1"
    );
    // The allocator setting `train` runs with, so that buffers are reused as they are there.
    qtbench_agent::keep_freed_tensor_memory();
    let values: Vec<f32> = (0..rows * cols)
        .map(|i| ((i as f32 * 0.618_034).fract() - 0.5) * 8.0)
        .collect();
    let data = || TensorData::new(values.clone(), [rows, cols]);
    let tracked = Tensor::<2>::from_data(data(), &Device::flex().autodiff()).require_grad();
    let plain = Tensor::<2>::from_data(data(), &Device::flex());
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into());
    println!(
        "{:<58} {:>9} {:>9} {:>7}",
        format!("kernel on [{rows} × {cols}], RAYON_NUM_THREADS {threads}"),
        "fused ms",
        "ops ms",
        "ratio"
    );
    for round in 1..=ROUNDS {
        for (label, x) in [
            ("critic Mish, value and slope (a trained critic)", &tracked),
            ("critic Mish, value only (targets, inference)", &plain),
        ] {
            let fused = ms_per_call(calls, x, mish);
            let ops = ms_per_call(calls, x, mish_by_tensor_ops);
            println!(
                "{:<58} {fused:>9.3} {ops:>9.3} {:>6.2}x   round {round}",
                label,
                ops / fused
            );
        }
    }
    Ok(())
}
