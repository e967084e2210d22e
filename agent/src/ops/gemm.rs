//! The f32 matrix product every host kernel calls: burn-flex's `gemm` call and its rule for
//! splitting a product across rayon's threads, in one place so that the linear layers and the
//! batched products cannot drift apart.

/// burn-flex's rule: split a product across rayon's threads from 192³ multiply-adds on (the
/// bf16 product too: on two threads no other threshold measured better).
const PARALLEL_THRESHOLD: usize = 192 * 192 * 192;

/// Whether an m × n × k product is split across rayon's threads ([`PARALLEL_THRESHOLD`]).
pub(crate) fn splits_across_threads((m, n, k): (usize, usize, usize)) -> bool {
    m.saturating_mul(n).saturating_mul(k) >= PARALLEL_THRESHOLD
}

/// burn-flex's f32 `gemm` call: `dst [m, n]` (row-major) = `dst` (when `accumulate`; else
/// written without being read) + lhs [m, k] · rhs [k, n], each operand its first element and
/// its (row, column) strides.
///
/// # Safety
/// Each operand's strides must address only elements of its allocation, and `dst` must be
/// valid for m × n writes.
pub(crate) unsafe fn gemm_raw(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    accumulate: bool,
    (lhs, lhs_rs, lhs_cs): (*const f32, isize, isize),
    (rhs, rhs_rs, rhs_cs): (*const f32, isize, isize),
    parallelism: gemm::Parallelism,
) {
    // SAFETY: the caller vouches for the operands and dst.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            n as isize,
            accumulate,
            lhs,
            lhs_cs,
            lhs_rs,
            rhs,
            rhs_cs,
            rhs_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}
