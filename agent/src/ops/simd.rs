//! Code the fused kernels vectorise: a closure compiled for AVX2 where the CPU has it, and an
//! exponential without a libm call, so that a loop of it vectorises.

/// Runs `work` compiled for AVX2 where the CPU has it. The kernels never fuse a multiply and an
/// add and keep fixed partial sums, so both paths round alike. `work` must be an
/// `#[inline(always)]` closure over `#[inline(always)]` code: a closure the compiler keeps apart
/// is compiled for the baseline CPU, and this would only jump to it (as it did for the layer
/// norm and the attention weights before their closures were marked).
#[inline(always)]
pub(crate) fn with_avx2<R>(work: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2<R>(work: impl FnOnce() -> R) -> R {
            work()
        }
        // SAFETY: AVX2 was just detected on this CPU.
        return unsafe { avx2(work) };
    }
    work()
}

/// eˣ in f32 without a libm call or a branch, so that a loop of it vectorises: Cephes' `expf`
/// (x = k·ln 2 + r with |r| ≤ ln 2 / 2, a degree-5 polynomial in r, then 2ᵏ through the
/// exponent bits), within 2 ulp of libm's over [−87, 88]. Inputs below −87 give e⁻⁸⁷ (not 0:
/// Mish's terms there are below f32's resolution either way), above 88 give 2¹²⁷·e^r; NaN
/// gives NaN.
#[inline(always)]
pub fn exp_approx(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5·2²³: adding it rounds to the nearest integer, which its low mantissa bits then hold.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2E + ROUND;
    let k = shifted - ROUND;
    let r = x - k * LN2_HI - k * LN2_LO;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let y = p * (r * r) + r + 1.0;
    let k_int = shifted.to_bits().wrapping_sub(ROUND.to_bits()) as i32;
    y * f32::from_bits(((k_int + 127) as u32) << 23)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vectorisable exponential against libm's over the range Mish feeds it, and at its
    /// edges.
    #[test]
    fn exp_approx_is_within_two_ulp_of_libm() {
        let mut worst = 0.0f64;
        for i in 0..=200_000 {
            let x = -87.0 + 107.0 * i as f32 / 200_000.0;
            let (approx, exact) = (exp_approx(x) as f64, (x as f64).exp());
            let ulp = (exact as f32).to_bits();
            let ulp = (f32::from_bits(ulp + 1) - f32::from_bits(ulp)) as f64;
            worst = worst.max((approx - exact).abs() / ulp);
        }
        assert!(worst <= 2.0, "worst error {worst} ulp");
        assert_eq!(exp_approx(0.0), 1.0);
        assert!(exp_approx(f32::NAN).is_nan());
        assert!(exp_approx(-1e4) > 0.0 && exp_approx(-1e4) < 2e-38);
        assert!(exp_approx(20.0).is_finite());
    }
}
