//! Twin Q(s, a) critics: MLPs on (normalised state, action), Mish as in the QT code or ReLU
//! with orthogonal initialisation as in CORL's CQL.

use crate::linear::linear;
use burn::config::Config;
use burn::module::Module;
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

/// The hidden layers' non-linearity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// QT's critics.
    #[default]
    Mish,
    /// CQL's (CORL) critics and actor.
    Relu,
}

/// Shape of each critic. Defaults are the QT code's: 3 hidden layers of 256, Mish, burn's
/// (PyTorch's) default initialisation.
#[derive(Config, Debug, PartialEq)]
pub struct CriticConfig {
    pub state_dim: usize,
    pub action_dim: usize,
    #[config(default = 256)]
    pub hidden: usize,
    #[config(default = 3)]
    pub hidden_layers: usize,
    #[config(default = "Activation::Mish")]
    pub activation: Activation,
    /// CORL's `orthogonal_init`: hidden weights orthogonal with gain √2, the output layer
    /// orthogonal with gain 0.01, biases 0.
    #[config(default = false)]
    pub orthogonal_init: bool,
}

/// One Q network.
#[derive(Module, Debug)]
pub struct QNetwork {
    layers: Vec<Linear>,
    /// ReLU instead of Mish (a plain flag: a module's fields must be modules).
    relu: bool,
}

/// A linear layer with weights from `initializer` and a zero bias (a fresh parameter, not a
/// mapped one: mapping would detach it from autodiff).
pub fn linear_with(d_in: usize, d_out: usize, initializer: Initializer, device: &Device) -> Linear {
    let mut layer = LinearConfig::new(d_in, d_out)
        .with_initializer(initializer)
        .init(device);
    layer.bias = Some(Initializer::Zeros.init([d_out], device));
    layer
}

impl QNetwork {
    /// Q values `[N, 1]` for states `[N, S]` and actions `[N, A]`.
    pub fn forward(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        let mut x = Tensor::cat(vec![states, actions], 1);
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = linear(layer, x);
            if i < last {
                x = if self.relu {
                    burn::tensor::activation::relu(x)
                } else {
                    mish(x)
                };
            }
        }
        x
    }
}

/// Mish, x·tanh(softplus(x)), written as x·n/(n + 2) with n = eˣ(eˣ + 2): one exponential
/// instead of burn's exp, log1p and tanh. Inputs above 20 are clamped inside the exponential,
/// where the ratio is 1 in f32 anyway.
///
/// The value and its slope are computed outside the autodiff graph, which then records one
/// product and one sum, x·slope + (value − x·slope), whose gradient is exactly the slope:
/// autodiff of the formula itself recorded seven operations and their backward passes (≈ 15 % of
/// a small training step). On the host both come from a few vectorised passes over plain
/// slices ([`mish_parts`]); elsewhere from tensor ops ([`mish_by_tensor_ops`]), a dozen passes
/// each with its own buffer, which were 22 % of a quick body cell's samples
/// (`docs/benchmarks.md`).
pub fn mish(x: Tensor<2>) -> Tensor<2> {
    if !crate::devices::is_host(&x.device()) || !crate::fused::fused_kernels() {
        return mish_by_tensor_ops(x);
    }
    let device = x.device();
    let shape = x.shape();
    let tracked = x.is_tracked();
    let plain = x.clone().without_autodiff();
    let inputs = plain
        .into_data()
        .try_into_vec::<f32>()
        .expect("the critics compute in f32");
    let parts = mish_parts(inputs, tracked);
    let host = device.clone().inner();
    let tensor =
        |values: Vec<f32>| Tensor::<2>::from_data(TensorData::new(values, shape.clone()), &host);
    if tracked {
        x * tensor(parts.slope).autodiff() + tensor(parts.offset).autodiff()
    } else if x.is_autodiff() {
        tensor(parts.value).autodiff()
    } else {
        tensor(parts.value)
    }
}

/// What [`mish`] needs of Mish at each input: its value (for a value alone), or its slope and
/// the offset value − x·slope (for a value and a gradient); the other fields are empty.
pub struct MishParts {
    pub value: Vec<f32>,
    pub slope: Vec<f32>,
    pub offset: Vec<f32>,
}

/// [`MishParts`] of `inputs` (their buffer reused), the slopes and offsets `with_slope`, else
/// the values, in passes over plain slices that the compiler vectorises (AVX2 where the CPU has
/// it, chosen at run time; the code never fuses a multiply and an add, so both paths round
/// alike). The exponential is
/// [`exp_approx`]; the rest follows [`mish_by_tensor_ops`]'s arithmetic step for step. A NaN
/// input gives NaN (the clamp is written so that it does not turn NaN into 20).
pub fn mish_parts(inputs: Vec<f32>, with_slope: bool) -> MishParts {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was just detected on this CPU.
        return unsafe { mish_parts_avx2(inputs, with_slope) };
    }
    mish_parts_portable(inputs, with_slope)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn mish_parts_avx2(inputs: Vec<f32>, with_slope: bool) -> MishParts {
    mish_parts_portable(inputs, with_slope)
}

#[inline(always)]
fn mish_parts_portable(mut inputs: Vec<f32>, with_slope: bool) -> MishParts {
    let mut e: Vec<f32> = inputs
        .iter()
        .map(|&x| exp_approx(if x > 20.0 { 20.0 } else { x }))
        .collect();
    if !with_slope {
        for (x, &e) in inputs.iter_mut().zip(&e) {
            let n = e * (e + 2.0);
            *x *= n / (n + 2.0);
        }
        return MishParts {
            value: inputs,
            slope: Vec::new(),
            offset: Vec::new(),
        };
    }
    // The slopes overwrite the exponentials and the offsets the inputs: no buffer beyond `e`.
    for (x, e) in inputs.iter_mut().zip(e.iter_mut()) {
        let (input, exp) = (*x, *e);
        let n = exp * (exp + 2.0);
        let t = n / (n + 2.0);
        let value = input * t;
        let sigmoid = exp / (exp + 1.0);
        let slope = t + input * (-(t * t) + 1.0) * sigmoid;
        *e = slope;
        *x = value - input * slope;
    }
    MishParts {
        value: Vec::new(),
        slope: e,
        offset: inputs,
    }
}

/// eˣ in f32 without a libm call or a branch, so that a loop of it vectorises: Cephes' `expf`
/// (x = k·ln 2 + r with |r| ≤ ln 2 / 2, a degree-5 polynomial in r, then 2ᵏ through the
/// exponent bits), within 2 ulp of libm's over [−87, 88]. Inputs below −87 give e⁻⁸⁷ (not 0: Mish's terms
/// there are below f32's resolution either way), above 88 give 2¹²⁷·e^r; NaN gives NaN.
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

/// [`mish`] by burn's tensor ops, for devices other than the host (and as the host kernel's
/// reference in tests).
pub fn mish_by_tensor_ops(x: Tensor<2>) -> Tensor<2> {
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

/// Q_φ1 and Q_φ2, trained on the same targets (double Q-learning).
#[derive(Module, Debug)]
pub struct TwinCritic {
    pub q1: QNetwork,
    pub q2: QNetwork,
}

impl CriticConfig {
    pub fn init_network(&self, device: &Device) -> QNetwork {
        let mut widths = vec![self.state_dim + self.action_dim];
        widths.extend(std::iter::repeat_n(self.hidden, self.hidden_layers));
        widths.push(1);
        let last = widths.len() - 2;
        QNetwork {
            layers: widths
                .windows(2)
                .enumerate()
                .map(|(i, w)| match (self.orthogonal_init, i == last) {
                    (false, _) => LinearConfig::new(w[0], w[1]).init(device),
                    (true, false) => linear_with(
                        w[0],
                        w[1],
                        Initializer::Orthogonal {
                            gain: std::f64::consts::SQRT_2,
                        },
                        device,
                    ),
                    (true, true) => {
                        linear_with(w[0], w[1], Initializer::Orthogonal { gain: 1e-2 }, device)
                    }
                })
                .collect(),
            relu: self.activation == Activation::Relu,
        }
    }

    pub fn init(&self, device: &Device) -> TwinCritic {
        TwinCritic {
            q1: self.init_network(device),
            q2: self.init_network(device),
        }
    }
}

impl TwinCritic {
    /// Both critics' values `[N, 1]`.
    pub fn forward(&self, states: Tensor<2>, actions: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (
            self.q1.forward(states.clone(), actions.clone()),
            self.q2.forward(states, actions),
        )
    }

    /// min(Q1, Q2) `[N, 1]`: the pessimistic value used for targets and action selection.
    pub fn min_q(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        let (q1, q2) = self.forward(states, actions);
        q1.min_pair(q2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The host's one-pass kernel against the tensor ops it replaces: values and gradients on
    /// 4096 inputs spread over [−30, 30] and the edges (0, the clamp at 20, large values), on
    /// an autodiff device and a plain one.
    #[test]
    fn the_host_mish_kernel_matches_the_tensor_ops() {
        let mut xs: Vec<f32> = (0..4087)
            .map(|i| ((i as f32 * 0.618_034).fract() - 0.5) * 60.0)
            .collect();
        xs.extend([0.0, -0.0, 19.999, 20.0, 20.001, 1e4, -1e4, 1e-8, -1e-8]);
        let n = xs.len();
        let run = |f: fn(Tensor<2>) -> Tensor<2>| {
            let device = Device::flex().autodiff();
            let x = Tensor::<2>::from_data(TensorData::new(xs.clone(), [64, n / 64]), &device)
                .require_grad();
            let y = f(x.clone());
            // A non-uniform upstream gradient, so the slope is checked element by element.
            let weights = Tensor::<2>::from_data(
                TensorData::new((0..n).map(|i| 1.0 + (i % 7) as f32).collect(), [64, n / 64]),
                &device,
            );
            let grads = (y.clone() * weights).sum().backward();
            let grad = x
                .grad(&grads)
                .unwrap()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            let plain = f(Tensor::<2>::from_data(
                TensorData::new(xs.clone(), [64, n / 64]),
                &Device::flex(),
            ));
            (
                y.into_data().try_to_vec::<f32>().unwrap(),
                grad,
                plain.into_data().try_to_vec::<f32>().unwrap(),
            )
        };
        assert_eq!(n % 64, 0, "the test's inputs fill a [64, _] tensor");
        let (value, grad, plain) = run(mish);
        let (value_ref, grad_ref, plain_ref) = run(mish_by_tensor_ops);
        for i in 0..n {
            let close = |a: f32, b: f32| (a - b).abs() <= 2e-6 * (1.0 + b.abs());
            assert!(
                close(value[i], value_ref[i]),
                "mish({}) {} vs {}",
                xs[i],
                value[i],
                value_ref[i]
            );
            assert!(close(plain[i], plain_ref[i]), "plain mish({})", xs[i]);
            assert!(
                close(grad[i], grad_ref[i]),
                "mish'({}) {} vs {}",
                xs[i],
                grad[i],
                grad_ref[i]
            );
        }
        let nan = mish_parts(vec![f32::NAN], true);
        assert!(
            nan.slope[0].is_nan() && nan.offset[0].is_nan(),
            "NaN stays NaN"
        );
        assert!(mish_parts(vec![f32::NAN], false).value[0].is_nan());
        let value_only = mish_parts(vec![1.0], false);
        assert!(value_only.slope.is_empty() && value_only.offset.is_empty());
    }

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

    #[test]
    fn mish_matches_its_definition_and_its_derivative() {
        let device = Device::default().autodiff();
        let xs = [-30.0f32, -5.0, -1.0, -0.1, 0.0, 0.3, 2.0, 15.0, 25.0, 80.0];
        let x = Tensor::<2>::from_data(TensorData::new(xs.to_vec(), [1, xs.len()]), &device)
            .require_grad();
        let y = mish(x.clone());
        let grads = y.clone().sum().backward();
        let dy = x
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let y = y.into_data().try_to_vec::<f32>().unwrap();
        // Outside autodiff (target critics, inference) the value is the same.
        let plain = mish(Tensor::<2>::from_data(
            TensorData::new(xs.to_vec(), [1, xs.len()]),
            &Device::default(),
        ))
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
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
