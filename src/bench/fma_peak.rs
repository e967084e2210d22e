//! This CPU's f32 multiply-add peak, measured: independent chains of fused multiply-adds in
//! the widest vectors the CPU has, on every thread at once. No f32 matrix product on this
//! machine can run faster, so a training step's matrix FLOPs at this rate bound the speed-up
//! over a reference step that any f32 implementation could reach, whatever its kernels.

use std::sync::Barrier;
use std::time::Instant;

/// Independent accumulators: more than the multiply-add latency × units of any current x86
/// core (4 cycles × 2 units), so the chains never wait on each other.
const CHAINS: usize = 12;

/// Iterations of every chain per timed run: about 50 ms at 100 GFLOP/s per thread.
const ITERATIONS: u64 = 20_000_000;

/// The measured peak, with the instructions that reached it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FmaPeak {
    pub gflops: f64,
    pub instructions: &'static str,
}

/// The widest f32 multiply-add this CPU runs: (lanes, its name, the chains' kernel).
type Kernel = (usize, &'static str, fn(u64) -> [f32; 2]);

fn widest_kernel() -> Option<Kernel> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Some((16, "AVX-512 FMA", x86::chains_avx512));
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return Some((8, "AVX2 FMA", x86::chains_avx2));
        }
    }
    None
}

/// GFLOP/s of `threads` threads each running the chains at the same time, best of 5; `None`
/// where this build has no probe for the CPU (not x86_64, or no FMA).
pub(crate) fn measure(threads: usize) -> Option<FmaPeak> {
    let (lanes, instructions, kernel) = widest_kernel()?;
    let threads = threads.max(1);
    let flops = (threads * CHAINS * lanes * 2) as f64 * ITERATIONS as f64;
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let start = Barrier::new(threads + 1);
        let seconds = std::thread::scope(|scope| {
            let workers: Vec<_> = (0..threads)
                .map(|_| {
                    scope.spawn(|| {
                        start.wait();
                        std::hint::black_box(kernel(std::hint::black_box(ITERATIONS)))
                    })
                })
                .collect();
            start.wait();
            let clock = Instant::now();
            for worker in workers {
                worker.join().expect("an FMA chain thread panicked");
            }
            clock.elapsed().as_secs_f64()
        });
        best = best.min(seconds);
    }
    Some(FmaPeak {
        gflops: flops / best / 1e9,
        instructions,
    })
}

/// One chain's value after `iterations` steps of a ← a·B + C from 0, computed one scalar
/// fused multiply-add at a time: what every lane of every vector chain must end at.
#[cfg(test)]
fn scalar_chain(iterations: u64) -> f32 {
    let mut a = 0.0f32;
    for _ in 0..iterations {
        a = a.mul_add(MULTIPLIER, ADDEND);
    }
    a
}

/// a ← a·B + C converges to C / (1 − B) = 1: no overflow, no subnormals, however long it runs.
const MULTIPLIER: f32 = 0.999_999;
const ADDEND: f32 = 1e-6;

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{ADDEND, CHAINS, MULTIPLIER};
    use std::arch::x86_64::*;

    /// A safe entry `$name` that checks the CPU for `$detect` and runs the chains in `$lanes`-lane
    /// vectors of `$vector` with `$features` enabled, returning the smallest and largest lane
    /// of any chain.
    macro_rules! chains {
        ($name:ident, $features:literal, [$($detect:tt),+], $lanes:literal, $vector:ty,
         $set1:ident, $zero:ident, $fmadd:ident, $store:ident) => {
            pub(super) fn $name(iterations: u64) -> [f32; 2] {
                assert!($(is_x86_feature_detected!($detect))&&+);
                #[target_feature(enable = $features)]
                unsafe fn chains(iterations: u64) -> [f32; 2] {
                    let b = $set1(MULTIPLIER);
                    let c = $set1(ADDEND);
                    let mut acc: [$vector; CHAINS] = [$zero(); CHAINS];
                    for _ in 0..iterations {
                        for a in acc.iter_mut() {
                            *a = $fmadd(*a, b, c);
                        }
                    }
                    let mut lanes = [0.0f32; $lanes];
                    let mut range = [f32::INFINITY, f32::NEG_INFINITY];
                    for a in acc {
                        // SAFETY: `lanes` holds one vector's f32s.
                        unsafe { $store(lanes.as_mut_ptr(), a) };
                        range = lanes
                            .iter()
                            .fold(range, |[lo, hi], &x| [lo.min(x), hi.max(x)]);
                    }
                    range
                }
                // SAFETY: the CPU has the features, checked above.
                unsafe { chains(iterations) }
            }
        };
    }

    chains!(
        chains_avx2,
        "avx2,fma",
        ["avx2", "fma"],
        8,
        __m256,
        _mm256_set1_ps,
        _mm256_setzero_ps,
        _mm256_fmadd_ps,
        _mm256_storeu_ps
    );
    chains!(
        chains_avx512,
        "avx512f",
        ["avx512f"],
        16,
        __m512,
        _mm512_set1_ps,
        _mm512_setzero_ps,
        _mm512_fmadd_ps,
        _mm512_storeu_ps
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vector chains compute the recurrence, every lane of every chain (a kernel the
    /// compiler had folded, or one that skipped chains, would end elsewhere), and the probe
    /// reports a rate for one and two threads.
    #[test]
    fn the_chains_run_the_recurrence_they_are_timed_for() {
        let Some((lanes, _, kernel)) = widest_kernel() else {
            assert!(measure(1).is_none());
            return;
        };
        assert!(lanes == 8 || lanes == 16);
        for iterations in [0, 1, 7, 1000] {
            let expected = scalar_chain(iterations);
            assert_eq!(kernel(iterations), [expected; 2], "{iterations} iterations");
        }
        assert_ne!(scalar_chain(1000), scalar_chain(999));
        for threads in [1, 2] {
            let peak = measure(threads).unwrap();
            assert!(peak.gflops.is_finite() && peak.gflops > 0.0, "{peak:?}");
        }
    }
}
