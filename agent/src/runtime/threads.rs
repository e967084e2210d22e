//! Running tensor work on the thread pool that burn-flex's kernels use.
//!
//! burn-flex splits large kernels (GEMM, element-wise maps) across rayon's pool. Called from a
//! thread outside the pool, every such kernel wakes a worker and puts the caller to sleep until
//! it is done: two context switches per kernel, several hundred kernels per training step
//! (`bench train --outside-pool` measures the difference). Called from a worker of the pool, the
//! kernels start on the calling thread, which then takes part in the work.

use crate::runtime::denormals::on_tensor_thread_start;

/// Runs `work` on a worker of a rayon pool with as many threads as rayon's global pool
/// (`RAYON_NUM_THREADS` or the core count), so the tensor kernels it calls run inline. The
/// pool's threads flush subnormal floats to zero unless told not to ([`crate::runtime::denormals`]).
pub fn on_tensor_threads<R: Send>(work: impl FnOnce() -> R + Send) -> R {
    match rayon::ThreadPoolBuilder::new()
        .num_threads(rayon::current_num_threads())
        .start_handler(|_| on_tensor_thread_start())
        .build()
    {
        Ok(pool) => pool.install(work),
        // Without a pool of its own the work still runs, only slower.
        Err(_) => work(),
    }
}

/// Runs `work` on the calling thread, outside any pool of its own, with the calling thread and
/// rayon's global pool treating subnormals as [`on_tensor_threads`]' pool does: the baseline
/// that differs from it in the thread placement alone (`bench train --outside-pool`).
pub fn outside_tensor_threads<R>(work: impl FnOnce() -> R) -> R {
    on_tensor_thread_start();
    // Threads inherit their creator's floating-point environment, so the global pool built
    // here would flush anyway; the start handler says so instead of relying on it. Building it
    // fails only when it already exists (something ran on it first): its threads then keep the
    // settings they started with.
    let _ = rayon::ThreadPoolBuilder::new()
        .start_handler(|_| on_tensor_thread_start())
        .build_global();
    work()
}

/// Two single-thread pools for two independent pieces of tensor work, one per core, each with
/// every kernel inline. burn-flex splits a large GEMM over the calling pool; on the 2-vCPU
/// machines this suite was built on, one [7936, 256] × [256, 256] GEMM split over two threads
/// ran slower than on one (`bench train`'s GEMM peak), while two such GEMMs on their own
/// threads run side by side. Results do not depend on it: each piece runs the same kernels.
pub struct SidePools {
    pools: Option<[rayon::ThreadPool; 2]>,
}

impl SidePools {
    /// Two pools when the current pool has at least two threads; otherwise none, and
    /// [`SidePools::join`] runs both pieces one after the other on the current thread.
    pub fn new() -> Self {
        let single = || {
            rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .thread_name(|i| format!("qtbench-side-{i}"))
                .start_handler(|_| on_tensor_thread_start())
                .build()
                .ok()
        };
        let pools = if rayon::current_num_threads() >= 2 {
            single().zip(single()).map(|(a, b)| [a, b])
        } else {
            None
        };
        Self { pools }
    }

    /// No pools: [`SidePools::join`] runs both pieces in turn (an accelerator, where host
    /// threads only queue kernels).
    pub fn none() -> Self {
        Self { pools: None }
    }

    /// Pools for work on `device`: two on a host device, none on an accelerator.
    pub fn for_device(device: &burn::tensor::Device) -> Self {
        if crate::runtime::devices::is_host(device) {
            Self::new()
        } else {
            Self::none()
        }
    }

    /// `(a(), b())`, side by side when there are two pools.
    pub fn join<RA: Send, RB: Send>(
        &self,
        a: impl FnOnce() -> RA + Send,
        b: impl FnOnce() -> RB + Send,
    ) -> (RA, RB) {
        match &self.pools {
            Some([pa, pb]) => std::thread::scope(|scope| {
                let other = scope.spawn(|| pb.install(b));
                let first = pa.install(a);
                (first, other.join().expect("a side pool's work panicked"))
            }),
            None => (a(), b()),
        }
    }
}

impl Default for SidePools {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for SidePools {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SidePools({})", if self.pools.is_some() { 2 } else { 0 })
    }
}
