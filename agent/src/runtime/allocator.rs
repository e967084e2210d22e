//! Keeping freed tensor buffers in the process.
//!
//! Every training step allocates and frees the same few hundred activation and gradient
//! buffers. glibc's malloc hands large ones back to the kernel on free (mmap threshold, heap
//! trimming) and then faults fresh zeroed pages in at the next step, a measurable share of a
//! small-config QT step (docs/benchmarks.md, `bench train --malloc-defaults`). Raising both
//! thresholds keeps the buffers for reuse. Other allocators keep them anyway.

/// Makes the C allocator reuse freed tensor buffers instead of returning them to the kernel.
/// Call once, early in a training process. A no-op where the allocator is not glibc's.
pub fn keep_freed_tensor_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // glibc caps the mmap threshold at 32 MiB on 64-bit targets; larger requests keep
        // their own mapping. Trimming starts only above 1 GiB of free heap.
        const MMAP_THRESHOLD: libc::c_int = 32 << 20;
        const TRIM_THRESHOLD: libc::c_int = 1 << 30;
        // SAFETY: mallopt only adjusts allocator parameters; it is safe to call at any time.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
            libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
        }
    }
}
