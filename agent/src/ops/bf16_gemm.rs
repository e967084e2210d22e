//! A matrix product with bf16 inputs and f32 sums, for CPUs with AVX512-BF16.
//!
//! burn-flex multiplies through the `gemm` crate, which has no bf16 path. AVX512-BF16's
//! `vdpbf16ps` multiplies 16 pairs of bf16 values and adds both products of each pair into an
//! f32 lane: twice the multiply-adds of an f32 FMA per instruction. Both operands are rounded
//! to bf16 while they are packed (to nearest, ties to even, denormals to zero: the
//! instruction's own conversion, [`to_bf16_bits`] on one value); products and sums stay f32,
//! as under PyTorch's bf16 autocast. Each output element is summed over k in the same order
//! whatever the threads, so the bits do not depend on their number.
//!
//! Layout: the right operand is packed in panels of [`NR`] columns, one 32-bit word per
//! (pair of k, column) holding the bf16 values of rows 2p and 2p + 1; the left operand keeps
//! the same pairs along k, either row by row (when k is contiguous in it) or in panels of
//! [`MR`] rows (when its rows are). The kernel broadcasts a left word against two vectors of
//! right words and accumulates an MR × NR block in registers. Both operands are packed a block
//! of k (and of rows) at a time, as the packed blocks are multiplied, so they stay in cache.

/// Rows of the output block one kernel call keeps in registers.
const MR: usize = 8;
/// Columns of the output block: two vectors of 16 f32 lanes.
const NR: usize = 32;
/// Pairs of k packed and multiplied at a time: a tile's share of the right block (16 KiB) and
/// of the left one (4 KiB) stay in L1, the whole right block (up to 512 columns) in L2.
const KC: usize = 128;
/// Rows of the left operand packed at a time (128 KiB at KC): a weight gradient's xᵀ (d_in
/// rows up to 256) is packed in one block, so x is read once (a smaller block measured slower:
/// docs/benchmarks.md).
const MC: usize = 256;

/// Whether this CPU runs [`gemm_bf16_into`] (AVX512-F, -BW and -BF16).
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The bf16 nearest `x` (ties to even) as its 16 bits; denormals become zeros of their sign,
/// NaNs stay (quiet) NaNs: what `vcvtne2ps2bf16` gives for one value.
pub fn to_bf16_bits(x: f32) -> u16 {
    let bits = x.to_bits();
    if x.is_nan() {
        return ((bits >> 16) | 0x0040) as u16;
    }
    if bits & 0x7f80_0000 == 0 {
        return ((bits >> 16) & 0x8000) as u16;
    }
    let round = 0x7fff + ((bits >> 16) & 1);
    (bits.wrapping_add(round) >> 16) as u16
}

/// `x` rounded to bf16, as an f32.
pub fn round_to_bf16(x: f32) -> f32 {
    f32::from_bits(u32::from(to_bf16_bits(x)) << 16)
}

/// An operand as (values, row stride, column stride), strides in elements.
pub(crate) type Operand<'a> = (&'a [f32], usize, usize);

/// `dst [m, n]` (row-major) = `dst` (when `accumulate`, else 0) + lhs [m, k] · rhs [k, n] with
/// both operands rounded to bf16, on rayon's threads when `parallel`.
///
/// # Panics
/// Where [`available`] is false, or `dst` is not m × n.
///
/// # Safety
/// Each operand's strides must address only elements inside its slice for its shape.
pub(crate) unsafe fn gemm_bf16_into(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    accumulate: bool,
    lhs: Operand<'_>,
    rhs: Operand<'_>,
    parallel: bool,
) {
    assert!(available(), "the bf16 matrix product needs AVX512-BF16");
    assert_eq!(dst.len(), m * n, "bf16 gemm: the output's size");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst.fill(0.0);
        }
        return;
    }
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the CPU has the features (asserted above); the caller vouches for the strides.
    unsafe {
        avx512::gemm((m, n, k), dst, accumulate, lhs, rhs, parallel)
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("{:?}", (lhs.1, rhs.1, parallel));
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;
    use std::cell::Cell;
    use std::mem::transmute;

    use rayon::prelude::*;

    use super::{Operand, KC, MC, MR, NR};

    /// The features every function here is compiled for.
    macro_rules! bf16_features {
        ($($item:item)*) => {
            $(#[target_feature(enable = "avx512f,avx512bw,avx512bf16")] $item)*
        };
    }

    thread_local! {
        /// Packing buffers reused across calls on this thread (taken while in use, so a call
        /// nested by rayon's work stealing gets fresh ones).
        static BUFFERS: Cell<(Vec<u32>, Vec<u32>)> = const { Cell::new((Vec::new(), Vec::new())) };
    }

    /// Lanes `0..count` of a 16-lane mask.
    #[inline]
    fn lanes(count: usize) -> __mmask16 {
        ((1u32 << count.min(16)) - 1) as __mmask16
    }

    /// `len` zeroed words in `buffer`, reusing its allocation.
    fn zeroed(buffer: &mut Vec<u32>, len: usize) {
        buffer.clear();
        buffer.resize(len, 0);
    }

    bf16_features! {
        /// `count` (≤ 16) words from two lines of f32: word j holds line0[j] (low half) and
        /// line1[j] (high half) as bf16; a missing line1 gives zeros.
        #[inline]
        unsafe fn interleave_pairs(
            line0: *const f32,
            line1: Option<*const f32>,
            count: usize,
            out: *mut u32,
        ) {
            // The u16 index of word j's halves: line0[j] is element j, line1[j] element 16 + j.
            const ORDER: [i16; 32] = {
                let mut order = [0i16; 32];
                let mut j = 0;
                while j < 16 {
                    order[2 * j] = j as i16;
                    order[2 * j + 1] = 16 + j as i16;
                    j += 1;
                }
                order
            };
            let mask = lanes(count);
            // SAFETY: masked loads and stores touch only lanes 0..count of each line and of
            // out.
            unsafe {
                let low = _mm512_maskz_loadu_ps(mask, line0);
                let high = match line1 {
                    Some(line) => _mm512_maskz_loadu_ps(mask, line),
                    None => _mm512_setzero_ps(),
                };
                // cvtne2ps puts its second argument in the low 16 bf16.
                let halves = transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(high, low));
                let order = _mm512_loadu_si512(ORDER.as_ptr().cast());
                let words = _mm512_permutexvar_epi16(order, halves);
                _mm512_mask_storeu_epi32(out.cast(), mask, words);
            }
        }

        /// `k` contiguous values of one line as ⌈k / 2⌉ words of consecutive pairs.
        #[inline]
        unsafe fn pair_line(line: *const f32, k: usize, out: *mut u32) {
            let mut at = 0;
            while at < k {
                let rest = k - at;
                // SAFETY: masked loads and stores stay inside the line's k values and its
                // words.
                unsafe {
                    let low = _mm512_maskz_loadu_ps(lanes(rest), line.wrapping_add(at));
                    let high = _mm512_maskz_loadu_ps(
                        lanes(rest.saturating_sub(16)),
                        line.wrapping_add(at + 16),
                    );
                    let halves = transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(high, low));
                    _mm512_mask_storeu_epi32(out.add(at / 2).cast(), lanes(rest.div_ceil(2)), halves);
                }
                at += 32;
            }
        }

        /// Panels of `width` columns from lines of k (each holding `columns` contiguous values,
        /// `stride` apart), `k` lines: (pair p, column j) at `(j / width) · pairs · width +
        /// p · width + j % width` with pairs = ⌈k / 2⌉. Each line is read once, front to back.
        unsafe fn interleave_lines(
            (values, stride): (*const f32, usize),
            k: usize,
            columns: usize,
            width: usize,
            out: *mut u32,
        ) {
            let pairs = k.div_ceil(2);
            let group = width.min(16);
            for p in 0..pairs {
                let line0 = values.wrapping_add(2 * p * stride);
                let line1 = (2 * p + 1 < k).then(|| values.wrapping_add((2 * p + 1) * stride));
                let mut first = 0;
                while first < columns {
                    let count = (columns - first).min(group);
                    let at = (first / width) * pairs * width + p * width + first % width;
                    // SAFETY: each line holds `columns` values; the panels hold every word.
                    unsafe {
                        interleave_pairs(
                            line0.add(first),
                            line1.map(|line| line.add(first)),
                            count,
                            out.add(at),
                        )
                    };
                    first += group;
                }
            }
        }

        /// Rows `rows` of the left operand, values `k0..k0 + k` of each, packed for the kernel:
        /// returns the words' (row, pair) strides within a block of MR rows (blocks MR · pairs
        /// words apart).
        unsafe fn pack_left(
            (values, rs, cs): Operand<'_>,
            rows: std::ops::Range<usize>,
            (k0, k): (usize, usize),
            out: &mut Vec<u32>,
        ) -> (usize, usize) {
            let pairs = k.div_ceil(2);
            zeroed(out, rows.len().div_ceil(MR) * MR * pairs);
            let base = values.as_ptr();
            if cs == 1 {
                // k contiguous: each row's pairs in turn.
                for (i, row) in rows.enumerate() {
                    // SAFETY: row `row` holds the operand's k values from row · rs.
                    unsafe { pair_line(base.add(row * rs + k0), k, out.as_mut_ptr().add(i * pairs)) };
                }
                (pairs, 1)
            } else {
                // Rows contiguous (rs = 1): panels of MR rows, each pair of k a run of MR words.
                // SAFETY: line p holds the rows' values from p · cs + rows.start.
                unsafe {
                    interleave_lines(
                        (base.add(k0 * cs + rows.start), cs),
                        k,
                        rows.len(),
                        MR,
                        out.as_mut_ptr(),
                    )
                };
                (1, MR)
            }
        }

        /// Columns `cols` of the right operand, rows `k0..k0 + k`, in panels of NR columns:
        /// (pair p, column j) at `(j / NR) · pairs · NR + p · NR + j % NR`, columns past the end
        /// zero.
        unsafe fn pack_right(
            (values, rs, cs): Operand<'_>,
            cols: std::ops::Range<usize>,
            (k0, k): (usize, usize),
            out: &mut Vec<u32>,
        ) {
            let pairs = k.div_ceil(2);
            zeroed(out, cols.len().div_ceil(NR) * pairs * NR);
            let base = values.as_ptr();
            if cs == 1 {
                // Rows of k contiguous: two rows' values interleaved, 16 columns at a time.
                // SAFETY: row p holds the columns' values from p · rs + cols.start.
                unsafe {
                    interleave_lines(
                        (base.add(k0 * rs + cols.start), rs),
                        k,
                        cols.len(),
                        NR,
                        out.as_mut_ptr(),
                    )
                };
            } else {
                // Columns contiguous along k (rs = 1): each column's pairs, spread into its
                // panel.
                let mut column = vec![0u32; pairs];
                for (j, col) in cols.enumerate() {
                    // SAFETY: column `col` holds the operand's k values from col · cs.
                    unsafe { pair_line(base.add(col * cs + k0), k, column.as_mut_ptr()) };
                    let at = (j / NR) * pairs * NR + j % NR;
                    for (p, &word) in column.iter().enumerate() {
                        out[at + p * NR] = word;
                    }
                }
            }
        }

        /// An R × 16·H block of the output: `c` (loaded when `accumulate`) plus the sum over
        /// every pair p of left word (r, p) against right words (p, ·), `cols` of the 16·H
        /// columns kept.
        #[allow(clippy::too_many_arguments)]
        unsafe fn tile<const R: usize, const H: usize>(
            pairs: usize,
            (a, a_row, a_pair): (*const u32, usize, usize),
            b: *const u32,
            (c, ldc): (*mut f32, usize),
            cols: usize,
            accumulate: bool,
        ) {
            let masks = [lanes(cols), lanes(cols.saturating_sub(16))];
            let mut acc = [[_mm512_setzero_ps(); H]; R];
            // SAFETY: the caller gives R rows of `cols` outputs at c (stride ldc), R rows of
            // `pairs` left words and `pairs` runs of NR right words.
            unsafe {
                if accumulate {
                    for (r, row) in acc.iter_mut().enumerate() {
                        for (h, lane) in row.iter_mut().enumerate() {
                            *lane = _mm512_maskz_loadu_ps(masks[h], c.add(r * ldc + 16 * h));
                        }
                    }
                }
                for p in 0..pairs {
                    let mut right = [_mm512_setzero_si512(); H];
                    for (h, v) in right.iter_mut().enumerate() {
                        *v = _mm512_loadu_si512(b.add(p * NR + 16 * h).cast());
                    }
                    for (r, row) in acc.iter_mut().enumerate() {
                        let word = *a.add(r * a_row + p * a_pair);
                        let left = transmute::<__m512i, __m512bh>(_mm512_set1_epi32(word as i32));
                        for (h, lane) in row.iter_mut().enumerate() {
                            *lane = _mm512_dpbf16_ps(*lane, left, transmute::<__m512i, __m512bh>(right[h]));
                        }
                    }
                }
                for (r, row) in acc.iter().enumerate() {
                    for (h, lane) in row.iter().enumerate() {
                        _mm512_mask_storeu_ps(c.add(r * ldc + 16 * h), masks[h], *lane);
                    }
                }
            }
        }

        /// Output rows `rows` × columns `cols` on this thread: k in blocks of KC pairs (the
        /// right block packed once per k block), rows in blocks of MC (the left block packed
        /// once per row block), then the kernel over every MR × NR tile. Each element's sum
        /// runs over k in the same order whatever the ranges.
        unsafe fn block(
            (n, k): (usize, usize),
            out: *mut f32,
            accumulate: bool,
            (lhs, rhs): (Operand<'_>, Operand<'_>),
            (rows, cols): (std::ops::Range<usize>, std::ops::Range<usize>),
        ) {
            let (mut left, mut right) = BUFFERS.take();
            for k0 in (0..k).step_by(2 * KC) {
                let kk = (k - k0).min(2 * KC);
                let pairs = kk.div_ceil(2);
                let accumulate = accumulate || k0 > 0;
                // SAFETY: the caller vouches for the operands' strides.
                unsafe { pack_right(rhs, cols.clone(), (k0, kk), &mut right) };
                for r0 in rows.clone().step_by(MC) {
                    let row_block = r0..rows.end.min(r0 + MC);
                    // SAFETY: as above.
                    let (a_row, a_pair) = unsafe { pack_left(lhs, row_block.clone(), (k0, kk), &mut left) };
                    for (cb, c0) in cols.clone().step_by(NR).enumerate() {
                        let width = (cols.end - c0).min(NR);
                        for (rb, i0) in row_block.clone().step_by(MR).enumerate() {
                            let height = (row_block.end - i0).min(MR);
                            let kernel = tile_for(height, width.div_ceil(16));
                            // SAFETY: the tile's rows and columns lie inside the output; the
                            // packed blocks hold every word the kernel reads.
                            unsafe {
                                kernel(
                                    pairs,
                                    (left.as_ptr().add(rb * MR * pairs), a_row, a_pair),
                                    right.as_ptr().add(cb * pairs * NR),
                                    (out.add(i0 * n + c0), n),
                                    width,
                                    accumulate,
                                )
                            };
                        }
                    }
                }
            }
            BUFFERS.set((left, right));
        }
    }

    type Tile =
        unsafe fn(usize, (*const u32, usize, usize), *const u32, (*mut f32, usize), usize, bool);

    /// The kernel for an R-row, H-vector tile.
    fn tile_for(rows: usize, halves: usize) -> Tile {
        macro_rules! pick {
            ($($r:literal)*) => {
                match (rows, halves) {
                    $(($r, 1) => tile::<$r, 1> as Tile, ($r, _) => tile::<$r, 2> as Tile,)*
                    _ => unreachable!("a tile has 1 to {MR} rows"),
                }
            };
        }
        pick!(1 2 3 4 5 6 7 8)
    }

    /// A row-major copy of an operand whose strides are neither 1 (a rare view).
    fn contiguous((values, rs, cs): Operand<'_>, rows: usize, cols: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            out.extend((0..cols).map(|c| values[r * rs + c * cs]));
        }
        out
    }

    /// See [`super::gemm_bf16_into`]. In parallel, each of rayon's threads takes a contiguous
    /// share of the output's rows (when m ≥ n) or columns: the other operand is packed by
    /// every thread, the split one once.
    ///
    /// # Safety
    /// As [`super::gemm_bf16_into`]; the CPU has AVX512-F, -BW and -BF16.
    pub(super) unsafe fn gemm(
        (m, n, k): (usize, usize, usize),
        dst: &mut [f32],
        accumulate: bool,
        lhs: Operand<'_>,
        rhs: Operand<'_>,
        parallel: bool,
    ) {
        let (lhs_copy, rhs_copy);
        let lhs = if lhs.1 != 1 && lhs.2 != 1 {
            lhs_copy = contiguous(lhs, m, k);
            (&lhs_copy[..], k, 1)
        } else {
            lhs
        };
        let rhs = if rhs.1 != 1 && rhs.2 != 1 {
            rhs_copy = contiguous(rhs, k, n);
            (&rhs_copy[..], n, 1)
        } else {
            rhs
        };
        let out = dst.as_mut_ptr() as usize;
        let threads = if parallel {
            rayon::current_num_threads()
        } else {
            1
        };
        let (split, unit) = if m >= n { (m, MR) } else { (n, NR) };
        let share = split.div_ceil(threads).div_ceil(unit) * unit;
        let run = |start: usize| {
            let part = start..split.min(start + share);
            let (rows, cols) = if m >= n { (part, 0..n) } else { (0..m, part) };
            // SAFETY: each share writes only its own rows or columns of dst; the caller
            // vouches for the operands.
            unsafe {
                block(
                    (n, k),
                    out as *mut f32,
                    accumulate,
                    (lhs, rhs),
                    (rows, cols),
                )
            }
        };
        if threads > 1 && share < split {
            (0..split)
                .step_by(share)
                .collect::<Vec<_>>()
                .into_par_iter()
                .for_each(run);
        } else {
            run(0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::host_tensor::testing::on_threads;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Σ over k of the bf16-rounded operands' products, in f64.
    fn reference(m: usize, n: usize, k: usize, a: Operand<'_>, b: Operand<'_>) -> Vec<f64> {
        let mut out = vec![0.0f64; m * n];
        for i in 0..m {
            for j in 0..n {
                out[i * n + j] = (0..k)
                    .map(|p| {
                        let x = round_to_bf16(a.0[i * a.1 + p * a.2]) as f64;
                        let y = round_to_bf16(b.0[p * b.1 + j * b.2]) as f64;
                        x * y
                    })
                    .sum();
            }
        }
        out
    }

    fn random(len: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    /// Row-major operands of an (m, n, k) product, uniform in [−1, 1), from `seed`.
    fn operands(seed: u64, (m, n, k): (usize, usize, usize)) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = random(m * k, &mut rng);
        (a, random(k * n, &mut rng))
    }

    fn product(
        (m, n, k): (usize, usize, usize),
        init: Option<&[f32]>,
        a: Operand<'_>,
        b: Operand<'_>,
        parallel: bool,
    ) -> Vec<f32> {
        let mut out = init.map_or_else(|| vec![f32::NAN; m * n], <[f32]>::to_vec);
        // A guard after the output: the kernel's masked stores must never reach it.
        const GUARD: f32 = 12345.0;
        out.extend([GUARD; 64]);
        // SAFETY: every test operand's strides address its own slice.
        unsafe { gemm_bf16_into((m, n, k), &mut out[..m * n], init.is_some(), a, b, parallel) };
        assert!(
            out[m * n..].iter().all(|&v| v == GUARD),
            "wrote past the output"
        );
        out.truncate(m * n);
        out
    }

    #[test]
    fn rounding_to_bf16_is_to_nearest_even_with_denormals_flushed() {
        let cases: [(f32, f32); 9] = [
            (1.0, 1.0),
            // 1 + 2⁻⁸ lies halfway between 1 and 1 + 2⁻⁷: ties go to the even 1.
            (1.0 + 1.0 / 256.0, 1.0),
            // 1 + 3·2⁻⁸ lies halfway between 1 + 2⁻⁷ and 1 + 2⁻⁶: the even one is 1 + 2⁻⁶.
            (1.0 + 3.0 / 256.0, 1.0 + 1.0 / 64.0),
            // Just above halfway rounds up.
            (1.0 + 1.0 / 256.0 + 1.0 / 65536.0, 1.0 + 1.0 / 128.0),
            (-2.5, -2.5),
            (1e-40, 0.0),
            (-1e-40, -0.0),
            (f32::INFINITY, f32::INFINITY),
            (f32::MAX, f32::INFINITY),
        ];
        for (x, rounded) in cases {
            assert_eq!(round_to_bf16(x).to_bits(), rounded.to_bits(), "{x:e}");
        }
        assert!(round_to_bf16(f32::NAN).is_nan());
    }

    #[test]
    fn the_vector_conversion_rounds_as_the_scalar_one() {
        if !available() {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // Random bit patterns: every exponent, denormals, infinities and NaNs among them.
        let values: Vec<f32> = (0..4099).map(|_| f32::from_bits(rng.random())).collect();
        // One row of k values times a 1 × 1 identity: the packed row is the rounded row,
        // read back through products with 1.
        for (i, &x) in values.iter().enumerate() {
            let got = product((1, 1, 1), None, (&[x], 1, 1), (&[1.0], 1, 1), false)[0];
            let want = round_to_bf16(x);
            // Compared as numbers: the zero accumulator turns −0 into +0.
            assert!(
                got == want || (got.is_nan() && want.is_nan()),
                "value {i} ({x:e}): vector {got:e}, scalar {want:e}"
            );
        }
    }

    #[test]
    fn bf16_gemm_gives_the_hand_computed_product() {
        if !available() {
            return;
        }
        // Small integers are exact in bf16: [[1, 2, 3], [4, 5, 6]] · [[1, 0], [0, 1], [2, −1]]
        // = [[7, −1], [16, −1]]; with the accumulator [[1, 1], [1, 1]] one more.
        let a = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b = [1.0f32, 0.0, 0.0, 1.0, 2.0, -1.0];
        let ab = product((2, 2, 3), None, (&a, 3, 1), (&b, 2, 1), false);
        assert_eq!(ab, [7.0, -1.0, 16.0, -1.0]);
        let plus = product((2, 2, 3), Some(&[1.0; 4]), (&a, 3, 1), (&b, 2, 1), false);
        assert_eq!(plus, [8.0, 0.0, 17.0, 0.0]);
        // 1 + 2⁻⁸ enters as 1: the product rounds its inputs, not only its sum.
        let fine = product(
            (1, 1, 1),
            None,
            (&[1.0 + 1.0 / 256.0], 1, 1),
            (&[3.0], 1, 1),
            false,
        );
        assert_eq!(fine, [3.0]);
    }

    #[test]
    fn bf16_gemm_matches_the_rounded_product_for_every_layout() {
        if !available() {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // Odd k, partial row and column tiles, a column tile of one vector, k past one packed
        // block (2·KC), rows past one packed block (MC).
        for (m, n, k) in [
            (1, 1, 1),
            (3, 5, 7),
            (9, 17, 33),
            (17, 40, 64),
            (64, 64, 257),
            (130, 3, 96),
            (300, 40, 70),
        ] {
            let a = random(m * k, &mut rng);
            let b = random(k * n, &mut rng);
            let c = random(m * n, &mut rng);
            // Each operand row-major, column-major, and through strides that are neither 1.
            let a_wide: Vec<f32> = a.iter().flat_map(|&x| [x, 0.0]).collect();
            let b_wide: Vec<f32> = b.iter().flat_map(|&x| [x, 0.0]).collect();
            let a_t: Vec<f32> = (0..k)
                .flat_map(|p| (0..m).map(move |i| (i, p)))
                .map(|(i, p)| a[i * k + p])
                .collect();
            let b_t: Vec<f32> = (0..n)
                .flat_map(|j| (0..k).map(move |p| (p, j)))
                .map(|(p, j)| b[p * n + j])
                .collect();
            let lefts: [Operand<'_>; 3] = [(&a, k, 1), (&a_t, 1, m), (&a_wide, 2 * k, 2)];
            let rights: [Operand<'_>; 3] = [(&b, n, 1), (&b_t, 1, k), (&b_wide, 2 * n, 2)];
            let want = reference(m, n, k, lefts[0], rights[0]);
            for left in lefts {
                for right in rights {
                    // Onto the output's values and onto nothing (NaNs that must not be read).
                    for (parallel, init) in [(false, Some(&c[..])), (true, Some(&c)), (false, None)]
                    {
                        let got = product((m, n, k), init, left, right, parallel);
                        for (idx, (&g, &w)) in got.iter().zip(&want).enumerate() {
                            let w = w + init.map_or(0.0, |c| c[idx] as f64);
                            // f32 sums of exact products: k roundings of at most |sum| · 2⁻²⁴.
                            let bound = 1e-6 * (k as f64 + 1.0) * (1.0 + w.abs());
                            assert!(
                                (g as f64 - w).abs() <= bound,
                                "({m}, {n}, {k}) strides {:?} {:?} [{idx}]: {g} against {w}",
                                (left.1, left.2),
                                (right.1, right.2)
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn bf16_gemm_stays_within_bf16_rounding_of_the_f32_product() {
        if !available() {
            return;
        }
        let (m, n, k) = (40, 48, 128);
        let (a, b) = operands(17, (m, n, k));
        let got = product((m, n, k), None, (&a, k, 1), (&b, n, 1), false);
        let mut largest = 0.0f64;
        for i in 0..m {
            for j in 0..n {
                let exact: f64 = (0..k)
                    .map(|p| a[i * k + p] as f64 * b[p * n + j] as f64)
                    .sum();
                let scale: f64 = (0..k)
                    .map(|p| (a[i * k + p] * b[p * n + j]).abs() as f64)
                    .sum();
                let error = (got[i * n + j] as f64 - exact).abs();
                // Each input's relative error is at most 2⁻⁹, so each product's 2⁻⁸.
                assert!(
                    error <= scale / 256.0,
                    "[{i}, {j}]: {error} against {scale}"
                );
                largest = largest.max(error / scale);
            }
        }
        // And it is rounded at all: an f32 product would sit near 1e-7.
        assert!(largest > 1e-5, "largest relative error {largest}");
    }

    #[test]
    fn bf16_gemm_is_bit_identical_on_any_thread_count() {
        if !available() {
            return;
        }
        let (m, n, k) = (200, 100, 200);
        let (a, b) = operands(23, (m, n, k));
        let run = |threads: usize, parallel: bool| {
            on_threads(threads, || {
                product((m, n, k), None, (&a, k, 1), (&b, n, 1), parallel)
            })
        };
        let bits = |v: Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let one = bits(run(1, false));
        assert_eq!(one, bits(run(1, true)));
        assert_eq!(one, bits(run(3, true)));
    }
}
