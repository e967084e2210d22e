//! Mish, x·tanh(softplus(x)), the QT critics' activation, as one operation of the autodiff
//! graph on the host.
//!
//! Written as x·n/(n + 2) with n = eˣ(eˣ + 2): one exponential instead of burn's exp, log1p and
//! tanh. Inputs above 20 are clamped inside the exponential, where the ratio is 1 in f32
//! anyway. Autodiff of that formula records seven operations and their backward passes; the
//! tensor-op path ([`mish_by_tensor_ops`]) instead computes the value and its slope outside the
//! graph and records one product and one sum, x·slope + (value − x·slope), whose gradient is
//! exactly the slope. On the host ([`crate::ops::fused`] on, f32 on burn-flex) [`mish`] is one
//! operation that computes that same expression and the slope in one pass over the input where
//! it lies, keeps the slope, and multiplies the output gradient by it on the way back: the
//! same bits as the product and sum it replaces, without their buffers, the input's copy out of
//! the tensor, or their two graph nodes.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{backend_extension, tensor::FloatTensor, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::{DType, Device, Tensor};

use crate::ops::host_tensor::{f32_values, flex_tensor};
use crate::ops::simd::{exp_approx, with_avx2};

/// Mish of `x`, elementwise.
pub fn mish<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let on_host = crate::ops::fused::fused_kernels()
        && x.dtype() == DType::F32
        && x.device().inner() == Device::flex();
    if !on_host {
        return mish_by_tensor_ops(x);
    }
    Tensor::from_dispatch(<Dispatch as MishOps>::fused_mish(x.into_dispatch()))
}

/// [`mish`] by burn's tensor ops, for devices other than the host (and as the host kernel's
/// reference in tests).
pub fn mish_by_tensor_ops<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let plain = x.clone().without_autodiff();
    let e = plain.clone().clamp_max(20.0).exp();
    let n = e.clone() * (e.clone() + 2.0);
    // tanh(softplus(x))
    let t = n.clone() / (n + 2.0);
    let value = plain.clone() * t.clone();
    if !x.is_tracked() {
        return if x.is_autodiff() {
            value.autodiff()
        } else {
            value
        };
    }
    // d/dx x·tanh(softplus(x)) = tanh(softplus(x)) + x·(1 − tanh²(softplus(x)))·σ(x)
    let sigmoid = e.clone() / (e + 1.0);
    let slope = t.clone() + plain.clone() * (t.square().neg() + 1.0) * sigmoid;
    let offset = value - plain * slope.clone();
    x * slope.autodiff() + offset.autodiff()
}

/// Mish as one operation of burn-flex and of its autodiff decorator.
#[backend_extension(Flex, Autodiff)]
pub trait MishOps: Backend {
    /// Mish of `x`, elementwise.
    fn fused_mish(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

impl MishOps for Flex {
    fn fused_mish(x: FlexTensor) -> FlexTensor {
        let shape = x.layout().shape().clone();
        flex_tensor(mish_values(&f32_values(&x)), shape)
    }
}

#[derive(Debug)]
struct MishBackward;

impl Backward<Flex, 1> for MishBackward {
    /// The slope at each input.
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let output_grad = grads.consume::<Flex>(&ops.node);
        let Some(node) = node_x else { return };
        let slope = f32_values(&ops.state);
        let g = f32_values(&output_grad);
        assert_eq!(g.len(), slope.len(), "mish: gradient of another shape");
        // The product's gradient in the path this replaces: g·slope.
        let mut dx = vec![0.0f32; g.len()];
        with_avx2(
            #[inline(always)]
            || {
                for ((d, g), s) in dx.iter_mut().zip(g.iter()).zip(slope.iter()) {
                    *d = g * s;
                }
            },
        );
        grads.register::<Flex>(node.id, flex_tensor(dx, ops.state.layout().shape().clone()));
    }
}

impl<C: CheckpointStrategy> MishOps for Autodiff<Flex, C> {
    fn fused_mish(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let (x, x_node) = x.into_parts();
        match MishBackward
            .prepare::<C>([x_node])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let shape = x.layout().shape().clone();
                let (output, slope) = mish_with_slope(&f32_values(&x));
                prep.finish(
                    flex_tensor(slope, shape.clone()),
                    flex_tensor(output, shape),
                )
            }
            OpsKind::UnTracked(prep) => prep.finish(<Flex as MishOps>::fused_mish(x)),
        }
    }
}

/// Mish of each input, x·n/(n + 2), as [`mish_by_tensor_ops`] computes a value outside
/// autodiff, in a loop the compiler vectorises (AVX2 where the CPU has it, chosen at run time;
/// the code never fuses a multiply and an add, so both paths round alike). A NaN input gives
/// NaN (the clamp is written so that it does not turn NaN into 20).
pub fn mish_values(inputs: &[f32]) -> Vec<f32> {
    let mut values = vec![0.0f32; inputs.len()];
    with_avx2(
        #[inline(always)]
        || {
            for (value, &x) in values.iter_mut().zip(inputs) {
                *value = x * exp_and_tanh_softplus(x).1;
            }
        },
    );
    values
}

/// What the graph needs of Mish at each input: the output x·slope + (value − x·slope) (the
/// tensor-op path's product and sum, rounded as they round) and the slope, step for step
/// [`mish_by_tensor_ops`]'s arithmetic.
pub fn mish_with_slope(inputs: &[f32]) -> (Vec<f32>, Vec<f32>) {
    // Loops over buffers allocated outside the AVX2 build: a `collect` inside it would be a
    // function of its own, built for the baseline CPU.
    let mut output = vec![0.0f32; inputs.len()];
    let mut slopes = vec![0.0f32; inputs.len()];
    with_avx2(
        #[inline(always)]
        || {
            for ((out, slope), &x) in output.iter_mut().zip(slopes.iter_mut()).zip(inputs) {
                let (e, t) = exp_and_tanh_softplus(x);
                let value = x * t;
                let sigmoid = e / (e + 1.0);
                let s = t + x * (-(t * t) + 1.0) * sigmoid;
                let offset = value - x * s;
                *out = x * s + offset;
                *slope = s;
            }
        },
    );
    (output, slopes)
}

/// (eˣ, tanh(softplus(x))) as [`mish_by_tensor_ops`] computes them: eˣ clamped at 20, n =
/// eˣ(eˣ + 2), then n / (n + 2). The clamp is written so that it does not turn NaN into 20.
#[inline(always)]
fn exp_and_tanh_softplus(x: f32) -> (f32, f32) {
    let e = exp_approx(if x > 20.0 { 20.0 } else { x });
    let n = e * (e + 2.0);
    (e, n / (n + 2.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// 4096 inputs spread over [−30, 30] and the edges (0, the clamp at 20, large values).
    fn inputs() -> Vec<f32> {
        let mut xs: Vec<f32> = (0..4087)
            .map(|i| ((i as f32 * 0.618_034).fract() - 0.5) * 60.0)
            .collect();
        xs.extend([0.0, -0.0, 19.999, 20.0, 20.001, 1e4, -1e4, 1e-8, -1e-8]);
        xs
    }

    /// Values on an autodiff device, the input's gradient under a non-uniform upstream
    /// gradient (so the slope is checked element by element), and values on a plain device.
    fn run(f: fn(Tensor<2>) -> Tensor<2>, xs: &[f32]) -> [Vec<f32>; 3] {
        let n = xs.len();
        assert_eq!(n % 64, 0, "the inputs fill a [64, _] tensor");
        let device = Device::flex().autodiff();
        let x = Tensor::<2>::from_data(TensorData::new(xs.to_vec(), [64, n / 64]), &device)
            .require_grad();
        let y = f(x.clone());
        let weights = Tensor::<2>::from_data(
            TensorData::new((0..n).map(|i| 1.0 + (i % 7) as f32).collect(), [64, n / 64]),
            &device,
        );
        let grads = (y.clone() * weights).sum().backward();
        let grad = values(x.grad(&grads).unwrap());
        let plain = f(Tensor::<2>::from_data(
            TensorData::new(xs.to_vec(), [64, n / 64]),
            &Device::flex(),
        ));
        [values(y), grad, values(plain)]
    }

    #[test]
    fn the_host_mish_kernel_matches_the_tensor_ops() {
        let xs = inputs();
        let fused = run(mish, &xs);
        let reference = run(mish_by_tensor_ops, &xs);
        for (what, (a, b)) in ["value", "gradient", "plain value"]
            .iter()
            .zip(fused.iter().zip(&reference))
        {
            for i in 0..xs.len() {
                assert!(
                    (a[i] - b[i]).abs() <= 2e-6 * (1.0 + b[i].abs()),
                    "{what} at {}: fused {}, burn {}",
                    xs[i],
                    a[i],
                    b[i]
                );
            }
        }
    }

    /// The one operation gives the bits of the graph it replaced: burn's product x·slope and
    /// sum with the offset value − x·slope forward, and the product's gradient g·slope back,
    /// from the same slopes.
    #[test]
    fn the_host_mish_op_has_the_bits_of_the_product_and_sum_it_replaces() {
        let xs = inputs();
        let n = xs.len();
        let device = Device::flex().autodiff();
        let upstream: Vec<f32> = (0..n).map(|i| 0.5 + (i % 5) as f32).collect();
        let (_, slopes) = mish_with_slope(&xs);
        let offsets: Vec<f32> = xs
            .iter()
            .zip(&slopes)
            .zip(mish_values(&xs))
            .map(|((&x, &s), value)| value - x * s)
            .collect();
        let tensor = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [n]), &device);
        let through = |f: &dyn Fn(Tensor<1>) -> Tensor<1>| {
            let x = tensor(&xs).require_grad();
            let y = f(x.clone());
            let grads = (y.clone() * tensor(&upstream)).sum().backward();
            let bits = |v: Vec<f32>| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            (bits(values(y)), bits(values(x.grad(&grads).unwrap())))
        };
        let fused = through(&|x| mish(x));
        let graph = through(&|x| x * tensor(&slopes) + tensor(&offsets));
        assert_eq!(fused.0, graph.0, "values");
        assert_eq!(fused.1, graph.1, "gradients");
        // And the value alone, outside autodiff, is x·n/(n + 2) itself.
        let plain = values(mish(Tensor::<1>::from_data(
            TensorData::new(xs.clone(), [n]),
            &Device::flex(),
        )));
        assert_eq!(plain, mish_values(&xs));
    }

    /// Gradients reach the ops before Mish, and an autodiff input that is not tracked gets the
    /// plain value.
    #[test]
    fn gradients_flow_through_mish_to_earlier_ops() {
        let device = Device::flex().autodiff();
        let xs = [-2.0f32, -0.5, 0.0, 0.7, 3.0, 25.0];
        let x = Tensor::<1>::from_data(TensorData::new(xs.to_vec(), [6]), &device).require_grad();
        let y = mish(x.clone().mul_scalar(2.0));
        let grad = values(x.grad(&y.sum().backward()).unwrap());
        let (_, slopes) = mish_with_slope(&xs.map(|x| x * 2.0));
        for (g, s) in grad.iter().zip(&slopes) {
            assert_eq!(*g, 2.0 * s);
        }
        let untracked = mish(Tensor::<1>::from_data(
            TensorData::new(xs.to_vec(), [6]),
            &device,
        ));
        assert!(!untracked.is_tracked());
        assert_eq!(values(untracked), mish_values(&xs));
    }

    #[test]
    fn nan_stays_nan() {
        assert!(mish_values(&[f32::NAN])[0].is_nan());
        let (value, slope) = mish_with_slope(&[f32::NAN]);
        assert!(value[0].is_nan() && slope[0].is_nan());
    }

    #[test]
    fn mish_matches_its_definition_and_its_derivative() {
        let device = Device::default().autodiff();
        let xs = [-30.0f32, -5.0, -1.0, -0.1, 0.0, 0.3, 2.0, 15.0, 25.0, 80.0];
        let x = Tensor::<2>::from_data(TensorData::new(xs.to_vec(), [1, xs.len()]), &device)
            .require_grad();
        let y = mish(x.clone());
        let grads = y.clone().sum().backward();
        let dy = values(x.grad(&grads).unwrap());
        let y = values(y);
        // Outside autodiff (target critics, inference) the value is the same.
        let plain = values(mish(Tensor::<2>::from_data(
            TensorData::new(xs.to_vec(), [1, xs.len()]),
            &Device::default(),
        )));
        for (u, v) in y.iter().zip(&plain) {
            assert!((u - v).abs() <= 1e-6 * (1.0 + u.abs()), "{u} vs {v}");
        }
        for (i, &x) in xs.iter().enumerate() {
            let x = x as f64;
            let softplus = x.exp().ln_1p();
            let expected = x * softplus.tanh();
            // d/dx x·tanh(sp(x)) = tanh(sp) + x·sech²(sp)·sigmoid(x)
            let sigmoid = 1.0 / (1.0 + (-x).exp());
            let expected_grad = softplus.tanh() + x * (1.0 - softplus.tanh().powi(2)) * sigmoid;
            assert!(
                (y[i] as f64 - expected).abs() < 1e-5 * (1.0 + expected.abs()),
                "mish({x})"
            );
            assert!(
                (dy[i] as f64 - expected_grad).abs() < 1e-4,
                "mish'({x}) = {} vs {expected_grad}",
                dy[i]
            );
        }
    }
}
