//! Inverted dropout with masks drawn from a seeded host generator.
//!
//! burn's `Dropout` draws each mask element through the backend's scalar random path, a large
//! share of a QT training step on the CPU (docs/benchmarks.md). Here one
//! ChaCha8 stream per training step yields 16 bits per element, compared against an integer
//! threshold: the masks cost a few milliseconds per step, and a run stays reproducible from
//! its seed without touching burn's process-wide generator. Off the host (`--device cuda`,
//! `vulkan`) the masks are drawn on the device instead ([`DropoutRng::device_mask`]), so no
//! mask crosses to the accelerator.

use burn::tensor::{Device, Distribution, Shape, Tensor, TensorData};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The source of dropout masks for one forward pass (or one training step).
#[derive(Debug, Clone)]
pub struct DropoutRng {
    rng: ChaCha8Rng,
}

impl DropoutRng {
    pub fn seed_from_u64(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// `x` with each element zeroed with probability `prob` and the rest scaled by
    /// 1 / (1 − prob), so that the expectation is unchanged.
    pub fn apply<const D: usize>(&mut self, x: Tensor<D>, prob: f64) -> Tensor<D> {
        if prob <= 0.0 {
            return x;
        }
        assert!(
            prob < 1.0,
            "dropout probability must be below 1, got {prob}"
        );
        let device = x.device();
        let mask = if crate::runtime::devices::is_host(&device) {
            let shape = x.shape();
            let mask = self.keep_mask(shape.num_elements(), prob);
            Tensor::<D>::from_data(TensorData::new(mask, shape), &device)
        } else {
            self.device_mask(x.shape(), prob, &device)
        };
        x * mask
    }

    /// The mask drawn on `device` by its own generator, seeded from this stream, so that an
    /// accelerator gets no host-to-device copy per layer and a run stays reproducible per
    /// device and seed (the masks differ from the host's).
    pub fn device_mask<const D: usize>(
        &mut self,
        shape: Shape,
        prob: f64,
        device: &Device,
    ) -> Tensor<D> {
        let _generator = crate::runtime::device_rng::lock();
        device.seed(self.rng.next_u64());
        Tensor::<D>::random(shape, Distribution::Uniform(0.0, 1.0), device)
            .greater_equal_elem(prob)
            .float()
            .mul_scalar(1.0 / (1.0 - prob))
    }

    /// `n` values, each 0 with probability `prob` and 1 / (1 − prob) otherwise. Each element
    /// takes 16 random bits, so `prob` is rounded to a multiple of 2⁻¹⁶ (0.1 → 0.100006).
    ///
    /// The bits come from one `fill_bytes` over the whole mask, 8 bytes per 4 elements (a
    /// partial last group still takes 8): the stream and the mask of a `next_u64` per 4
    /// elements, without a call per draw, and a select loop the compiler vectorises.
    pub fn keep_mask(&mut self, n: usize, prob: f64) -> Vec<f32> {
        let threshold = (prob * 65_536.0).round() as u32;
        let kept = (1.0 / (1.0 - prob)) as f32;
        let mut draws = vec![0u16; n.div_ceil(4) * 4];
        self.rng.fill_bytes(bytemuck::cast_slice_mut(&mut draws));
        let mut mask = vec![0.0f32; n];
        keep_where(&mut mask, &draws, threshold, kept);
        mask
    }
}

/// `kept` where the little-endian draw is at least `threshold`, 0 elsewhere. The values are
/// moved into the closure: captured by reference, the threshold was re-read from memory for
/// every element and the loop stayed scalar.
fn keep_where(mask: &mut [f32], draws: &[u16], threshold: u32, kept: f32) {
    crate::ops::simd::with_avx2(
        #[inline(always)]
        move || {
            for (m, &draw) in mask.iter_mut().zip(draws) {
                *m = if u32::from(u16::from_le(draw)) >= threshold {
                    kept
                } else {
                    0.0
                };
            }
        },
    );
}

/// [`DropoutRng::apply`] when a generator is given (training), the identity otherwise.
pub fn maybe_dropout<const D: usize>(
    x: Tensor<D>,
    rng: Option<&mut DropoutRng>,
    prob: f64,
) -> Tensor<D> {
    match rng {
        Some(rng) => rng.apply(x, prob),
        None => x,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_keeps_the_expected_fraction_and_scale() {
        let mut rng = DropoutRng::seed_from_u64(7);
        let mask = rng.keep_mask(200_001, 0.1);
        assert_eq!(mask.len(), 200_001);
        let kept = mask.iter().filter(|&&m| m > 0.0).count() as f64 / mask.len() as f64;
        assert!((kept - 0.9).abs() < 0.003, "kept fraction {kept}");
        assert!(mask
            .iter()
            .all(|&m| m == 0.0 || (m - 1.0 / 0.9).abs() < 1e-6));
        let mean = mask.iter().map(|&m| m as f64).sum::<f64>() / mask.len() as f64;
        assert!((mean - 1.0).abs() < 0.005, "mean {mean}");
    }

    /// The mask of one `next_u64` per 4 elements, 16 bits each from the lowest: the draw
    /// [`DropoutRng::keep_mask`] must reproduce bit for bit.
    fn mask_one_draw_at_a_time(rng: &mut DropoutRng, n: usize, prob: f64) -> Vec<f32> {
        let threshold = (prob * 65_536.0).round() as u64;
        let kept = (1.0 / (1.0 - prob)) as f32;
        let mut mask = vec![0.0f32; n];
        for chunk in mask.chunks_mut(4) {
            let bits = rng.rng.next_u64();
            for (lane, m) in chunk.iter_mut().enumerate() {
                let draw = (bits >> (16 * lane)) & 0xffff;
                *m = if draw >= threshold { kept } else { 0.0 };
            }
        }
        mask
    }

    /// Same masks and the same stream afterwards as a draw at a time, for lengths around the
    /// 4-element groups and ChaCha's 64-byte blocks, one mask after another from one stream.
    #[test]
    fn masks_are_the_draw_at_a_time_masks() {
        let mut whole = DropoutRng::seed_from_u64(11);
        let mut one_by_one = DropoutRng::seed_from_u64(11);
        for (n, prob) in [
            (1, 0.1),
            (3, 0.5),
            (4, 0.1),
            (5, 0.25),
            (31, 0.1),
            (33, 0.9),
        ]
        .into_iter()
        .chain([(127, 0.1), (129, 0.3), (1000, 0.1), (4097, 0.05)])
        {
            let fast = whole.keep_mask(n, prob);
            let reference = mask_one_draw_at_a_time(&mut one_by_one, n, prob);
            assert_eq!(
                fast.iter().map(|m| m.to_bits()).collect::<Vec<_>>(),
                reference.iter().map(|m| m.to_bits()).collect::<Vec<_>>(),
                "n {n}, prob {prob}"
            );
        }
        assert_eq!(whole.rng.next_u64(), one_by_one.rng.next_u64());
    }

    #[test]
    fn masks_repeat_for_a_seed_and_differ_across_seeds() {
        let a = DropoutRng::seed_from_u64(1).keep_mask(1000, 0.5);
        let b = DropoutRng::seed_from_u64(1).keep_mask(1000, 0.5);
        let c = DropoutRng::seed_from_u64(2).keep_mask(1000, 0.5);
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn device_drawn_masks_repeat_for_a_seed_and_keep_the_expected_fraction() {
        let device = burn::tensor::Device::flex();
        let draw = |seed: u64| {
            DropoutRng::seed_from_u64(seed)
                .device_mask::<2>(Shape::new([400, 500]), 0.1, &device)
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()
        };
        let (a, b, c) = (draw(3), draw(3), draw(4));
        assert_eq!(a, b);
        assert_ne!(a, c);
        let kept = a.iter().filter(|&&m| m > 0.0).count() as f64 / a.len() as f64;
        assert!((kept - 0.9).abs() < 0.003, "kept fraction {kept}");
        assert!(a.iter().all(|&m| m == 0.0 || (m - 1.0 / 0.9).abs() < 1e-6));
    }

    #[test]
    fn zero_probability_is_the_identity() {
        let device = burn::tensor::Device::default();
        let x = Tensor::<2>::from_data([[1.0f32, -2.0], [3.0, 4.0]], &device);
        let y = DropoutRng::seed_from_u64(0).apply(x.clone(), 0.0);
        assert_eq!(x.into_data(), y.into_data());
    }
}
