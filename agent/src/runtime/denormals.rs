//! Subnormal floats flushed to zero on the threads that run the tensor kernels.
//!
//! Training produces values below f32's smallest normal number (1.2e-38): the far tails of a
//! softmax, activations of large negative inputs, squared tiny gradients. On x86 every
//! instruction that reads or writes one takes a microcode assist, tens of times slower than the
//! instruction itself, so a GEMM whose operands hold many of them slows down several-fold late
//! in training (measured: docs/training.md, the subnormal floats paragraph). TensorFlow sets the same two flags on its CPU threads for the same reason. Flushing changes
//! only values that are already below 1.2e-38 and is deterministic, but a run's later steps can
//! then differ from IEEE arithmetic's in the last digits. Set
//! `QTBENCH_KEEP_DENORMALS=1` to keep IEEE subnormals (to time the difference, or to repeat a
//! run made before qtbench flushed them).

/// The environment variable that keeps IEEE subnormals on the tensor threads.
pub const KEEP_DENORMALS_VAR: &str = "QTBENCH_KEEP_DENORMALS";

/// Whether the tensor threads flush subnormals: unless [`KEEP_DENORMALS_VAR`] is set to
/// something other than `0` or nothing.
pub fn tensor_threads_flush_denormals() -> bool {
    std::env::var_os(KEEP_DENORMALS_VAR).is_none_or(|v| v.is_empty() || v == "0")
}

/// What every tensor thread runs when it starts: [`flush_denormals_on_this_thread`] unless
/// the environment asks to keep subnormals.
pub fn on_tensor_thread_start() {
    if tensor_threads_flush_denormals() {
        flush_denormals_on_this_thread();
    }
}

/// Sets flush-to-zero (and, on x86, denormals-are-zero) for the calling thread, so that its
/// float arithmetic treats subnormal inputs and results as zero. A no-op on other
/// architectures.
pub fn flush_denormals_on_this_thread() {
    #[cfg(target_arch = "x86_64")]
    {
        /// MXCSR's flush-to-zero (bit 15) and denormals-are-zero (bit 6) flags.
        const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr/ldmxcsr only read and write the calling thread's SSE control
        // register; FTZ and DAZ change no memory and no exception masks.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack, preserves_flags));
            csr |= FTZ_DAZ;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, preserves_flags));
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        /// FPCR's flush-to-zero flag.
        const FZ: u64 = 1 << 24;
        let mut fpcr: u64;
        // SAFETY: reads and writes only the calling thread's floating-point control register.
        unsafe {
            std::arch::asm!("mrs {}, fpcr", out(reg) fpcr, options(nomem, nostack));
            fpcr |= FZ;
            std::arch::asm!("msr fpcr, {}", in(reg) fpcr, options(nomem, nostack));
        }
    }
}

/// Whether the calling thread flushes subnormal results to zero (measured, not read from a
/// register, so it holds on any architecture).
pub fn this_thread_flushes_denormals() -> bool {
    let smallest_normal = std::hint::black_box(f32::MIN_POSITIVE);
    smallest_normal / std::hint::black_box(4.0_f32) == 0.0
}
