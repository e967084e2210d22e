//! Running tensor work on the thread pool that burn-flex's kernels use.
//!
//! burn-flex splits large kernels (GEMM, element-wise maps) across rayon's pool. Called from a
//! thread outside the pool, every such kernel wakes a worker and puts the caller to sleep until
//! it is done: two context switches per kernel, several hundred kernels per training step
//! (≈ 7 % of a small-config step in the scheduler). Called from a worker of the pool, the
//! kernels start on the calling thread, which then takes part in the work.

/// Runs `work` on a worker of a rayon pool with as many threads as rayon's global pool
/// (`RAYON_NUM_THREADS` or the core count), so the tensor kernels it calls run inline.
pub fn on_tensor_threads<R: Send>(work: impl FnOnce() -> R + Send) -> R {
    match rayon::ThreadPoolBuilder::new()
        .num_threads(rayon::current_num_threads())
        .build()
    {
        Ok(pool) => pool.install(work),
        // Without a pool of its own the work still runs, only slower.
        Err(_) => work(),
    }
}
