//! Adam's update of a parameter as one pass on the host, with burn's bits.
//!
//! burn's `Adam` and `AdamW` update each parameter through about a dozen tensor operations (the
//! two moments, their bias correction, the step, the weight decay), each a pass over the
//! parameter into a buffer of its own. On the host ([`crate::ops::fused`] on, f32 on burn-flex)
//! [`FusedAdamConfig::init`]'s optimiser does those operations element by element in one loop,
//! in burn's order and at its f32 rounding, so every parameter gets exactly burn's update (the
//! tests compare the bits). Its state per parameter is burn's own `AdamState` or `AdamWState`,
//! so a checkpoint is the same file either way. Elsewhere it calls burn's optimiser.

use burn::config::Config;
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{
    Adam, AdamConfig, AdamState, AdamW, AdamWConfig, AdamWState, AdaptiveMomentumState,
    LearningRate, ModuleOptimizer, Optimizer,
};
use burn::tensor::{DType, Device, Tensor, TensorData};

use crate::ops::simd::with_avx2;

/// Adam, or AdamW with `decoupled`, as burn defines them (no AMSGrad).
#[derive(Config, Debug)]
pub struct FusedAdamConfig {
    #[config(default = 0.9)]
    pub beta_1: f32,
    #[config(default = 0.999)]
    pub beta_2: f32,
    /// burn's default.
    #[config(default = 1e-5)]
    pub epsilon: f32,
    /// Adam: an L2 penalty added to the gradient (burn's `WeightDecayConfig`; 0 adds none).
    /// AdamW: the decoupled decay rate per unit of learning rate.
    #[config(default = 0.0)]
    pub weight_decay: f32,
    /// AdamW's update (bias-corrected moments, decay applied to the parameter) instead of Adam's.
    #[config(default = false)]
    pub decoupled: bool,
}

impl FusedAdamConfig {
    /// The optimiser for a whole module, as burn's `AdamConfig::init` / `AdamWConfig::init`.
    pub fn init(&self) -> ModuleOptimizer {
        if self.decoupled {
            ModuleOptimizer::from(Fused {
                config: self.clone(),
                reference: AdamWConfig::new()
                    .with_beta_1(self.beta_1)
                    .with_beta_2(self.beta_2)
                    .with_epsilon(self.epsilon)
                    .with_weight_decay(self.weight_decay)
                    .build(),
            })
        } else {
            ModuleOptimizer::from(Fused {
                config: self.clone(),
                reference: AdamConfig::new()
                    .with_beta_1(self.beta_1)
                    .with_beta_2(self.beta_2)
                    .with_epsilon(self.epsilon)
                    .with_weight_decay(
                        (self.weight_decay > 0.0)
                            .then(|| WeightDecayConfig::new(self.weight_decay)),
                    )
                    .build(),
            })
        }
    }
}

/// The fused update on the host, burn's optimiser `R` (`Adam` or `AdamW`, the same rule)
/// elsewhere; the state is `R`'s.
#[derive(Clone)]
struct Fused<R> {
    config: FusedAdamConfig,
    reference: R,
}

/// burn's optimiser a [`Fused`] one stands in for: how its state holds the moments.
trait Reference: Optimizer {
    fn momentum<const D: usize>(state: Self::State<D>) -> AdaptiveMomentumState<D>;
    fn state<const D: usize>(momentum: AdaptiveMomentumState<D>) -> Self::State<D>;
}

impl Reference for Adam {
    fn momentum<const D: usize>(state: AdamState<D>) -> AdaptiveMomentumState<D> {
        state.momentum
    }
    fn state<const D: usize>(momentum: AdaptiveMomentumState<D>) -> AdamState<D> {
        AdamState::new(momentum)
    }
}

impl Reference for AdamW {
    fn momentum<const D: usize>(state: AdamWState<D>) -> AdaptiveMomentumState<D> {
        state.momentum
    }
    fn state<const D: usize>(momentum: AdaptiveMomentumState<D>) -> AdamWState<D> {
        AdamWState { momentum }
    }
}

impl<R: Reference> Optimizer for Fused<R> {
    type State<const D: usize> = R::State<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        if !on_host(&tensor) {
            return self.reference.step(lr, tensor, grad, state);
        }
        let momentum = state.map(R::momentum);
        let (tensor, momentum) = update(&self.config, lr, tensor, grad, momentum);
        (tensor, Some(R::state(momentum)))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        R::to_device(state, device)
    }
}

/// Whether the fused loop takes this parameter.
fn on_host<const D: usize>(tensor: &Tensor<D>) -> bool {
    crate::ops::fused::fused_kernels()
        && tensor.dtype() == DType::F32
        && tensor.device().inner() == Device::flex()
}

fn values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor
        .into_data()
        .try_into_vec::<f32>()
        .expect("an f32 host tensor")
}

/// One parameter's update in one pass: the new parameter and moments, and the step count.
fn update<const D: usize>(
    config: &FusedAdamConfig,
    lr: LearningRate,
    tensor: Tensor<D>,
    grad: Tensor<D>,
    state: Option<AdaptiveMomentumState<D>>,
) -> (Tensor<D>, AdaptiveMomentumState<D>) {
    let (device, shape) = (tensor.device(), tensor.shape());
    let mut param = values(tensor);
    let grad = values(grad);
    let (time, mut m1, mut m2, fresh) = match state {
        Some(state) => (
            state.time + 1,
            values(state.moment_1),
            values(state.moment_2),
            false,
        ),
        None => (1, vec![0.0; param.len()], vec![0.0; param.len()], true),
    };
    let FusedAdamConfig {
        beta_1,
        beta_2,
        epsilon,
        weight_decay,
        decoupled,
    } = *config;
    // Each line is one of burn's tensor operations, in its order and f32 rounding.
    let factors = (1.0 - beta_1, 1.0 - beta_2);
    let t = time as i32;
    let lr32 = lr as f32;
    let slices = (&mut param[..], &grad[..], &mut m1[..], &mut m2[..]);
    if decoupled {
        // burn's AdamW: m̂ = m₁/(1 − β₁ᵗ), v̂ = m₂/(1 − β₂ᵗ), θ(1 − lr·λ) − lr·m̂/(√v̂ + ε).
        let (correction_1, correction_2) = (1.0 - beta_1.powi(t), 1.0 - beta_2.powi(t));
        let decay_rate = lr * weight_decay as f64;
        // burn skips the decay at a rate of 0; θ·1 is θ exactly, so the loop need not branch.
        let keep = if decay_rate == 0.0 {
            1.0
        } else {
            (1.0 - decay_rate) as f32
        };
        let step = |p: f32, m1: f32, m2: f32| {
            let delta = (m1 / correction_1) / ((m2 / correction_2).sqrt() + epsilon);
            p * keep - delta * lr32
        };
        with_avx2(
            #[inline(always)]
            || each(slices, (beta_1, beta_2), factors, fresh, |_, g| g, step),
        );
    } else {
        // burn's Adam: g + λθ, then m₁·(√(1 − β₂ᵗ)/(1 − β₁ᵗ)) / (√m₂ + ε·√(1 − β₂ᵗ)).
        let correction_2_sqrt = (1.0 - beta_2.powi(t)).sqrt();
        let combined = correction_2_sqrt / (1.0 - beta_1.powi(t));
        let scaled_epsilon = epsilon * correction_2_sqrt;
        let step =
            |p: f32, m1: f32, m2: f32| p - ((m1 * combined) / (m2.sqrt() + scaled_epsilon)) * lr32;
        if weight_decay > 0.0 {
            let l2 = |p: f32, g: f32| p * weight_decay + g;
            with_avx2(
                #[inline(always)]
                || each(slices, (beta_1, beta_2), factors, fresh, l2, step),
            );
        } else {
            with_avx2(
                #[inline(always)]
                || each(slices, (beta_1, beta_2), factors, fresh, |_, g| g, step),
            );
        }
    }
    let tensor = |v: Vec<f32>| Tensor::<D>::from_data(TensorData::new(v, shape.clone()), &device);
    let state = AdaptiveMomentumState::new(time, tensor(m1), tensor(m2));
    (tensor(param), state)
}

/// Every element's update in one pass: the gradient through `gradient` (Adam's L2 term), burn's
/// moment updates (its first step: (1 − β)·g and (1 − β)·g²), the parameter through `step`. The
/// branches sit outside the loop, so it vectorises; no multiply and add fuse, so it rounds as
/// burn's passes do.
#[inline(always)]
fn each(
    (param, grad, m1, m2): (&mut [f32], &[f32], &mut [f32], &mut [f32]),
    (beta_1, beta_2): (f32, f32),
    (factor_1, factor_2): (f32, f32),
    fresh: bool,
    gradient: impl Fn(f32, f32) -> f32,
    step: impl Fn(f32, f32, f32) -> f32,
) {
    let elements = param
        .iter_mut()
        .zip(grad)
        .zip(m1.iter_mut().zip(m2.iter_mut()));
    if fresh {
        for ((p, &g), (m1, m2)) in elements {
            let g = gradient(*p, g);
            *m1 = g * factor_1;
            *m2 = (g * g) * factor_2;
            *p = step(*p, *m1, *m2);
        }
    } else {
        for ((p, &g), (m1, m2)) in elements {
            let g = gradient(*p, g);
            *m1 = *m1 * beta_1 + g * factor_1;
            *m2 = *m2 * beta_2 + (g * g) * factor_2;
            *p = step(*p, *m1, *m2);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Module;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::GradientsParams;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    #[derive(Module, Debug)]
    struct Net {
        first: Linear,
        second: Linear,
    }

    /// The same network at every call (the device's generator held, as other tests draw too).
    fn net(device: &Device) -> Net {
        let _rng = crate::runtime::device_rng::lock();
        device.seed(5);
        let net = Net {
            first: LinearConfig::new(7, 33).init(device),
            second: LinearConfig::new(33, 3).init(device),
        };
        crate::runtime::device_rng::initialize_now(&net);
        net
    }

    fn loss(net: &Net, step: usize, device: &Device) -> Tensor<1> {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + step as u64);
        let x: Vec<f32> = (0..19 * 7)
            .map(|_| rng.sample::<f32, _>(StandardNormal) * 2.0)
            .collect();
        let x = Tensor::<2>::from_data(TensorData::new(x, [19, 7]), device);
        let y = net.second.forward(net.first.forward(x).tanh());
        // Gradients of every sign and scale (and exact zeros where the square's slope is 0).
        (y.clone() * y.clone() * y.clone() - y).mean().reshape([1])
    }

    fn bits(net: &Net) -> Vec<u32> {
        let mut out = Vec::new();
        for t in [net.first.weight.val(), net.second.weight.val()] {
            out.extend(
                t.into_data()
                    .try_to_vec::<f32>()
                    .unwrap()
                    .into_iter()
                    .map(f32::to_bits),
            );
        }
        for layer in [&net.first, &net.second] {
            let bias = layer.bias.as_ref().unwrap().val();
            out.extend(
                bias.into_data()
                    .try_to_vec::<f32>()
                    .unwrap()
                    .into_iter()
                    .map(f32::to_bits),
            );
        }
        out
    }

    /// Six steps of `fused` and of `reference` from the same network and gradients, with a
    /// changing learning rate: the parameters' bits after each step.
    fn trajectories(
        mut fused: ModuleOptimizer,
        mut reference: ModuleOptimizer,
    ) -> Vec<(Vec<u32>, Vec<u32>)> {
        let device = Device::flex().autodiff();
        let (mut a, mut b) = (net(&device), net(&device));
        let mut out = Vec::new();
        for step in 0..6 {
            let lr = 1e-2 / (1.0 + step as f64);
            let grads_a = GradientsParams::from_grads(loss(&a, step, &device).backward(), &a);
            let grads_b = GradientsParams::from_grads(loss(&b, step, &device).backward(), &b);
            a = fused.step(lr, a, grads_a);
            b = reference.step(lr, b, grads_b);
            out.push((bits(&a.valid()), bits(&b.valid())));
        }
        out
    }

    fn assert_same_bits(what: &str, runs: Vec<(Vec<u32>, Vec<u32>)>) {
        for (step, (fused, reference)) in runs.into_iter().enumerate() {
            let differ = fused.iter().zip(&reference).filter(|(x, y)| x != y).count();
            assert_eq!(
                differ, 0,
                "{what}, step {step}: {differ} parameters differ from burn's"
            );
        }
    }

    #[test]
    fn adam_gives_burns_bits() {
        assert_same_bits(
            "Adam",
            trajectories(
                FusedAdamConfig::new().with_epsilon(1e-8).init(),
                AdamConfig::new().with_epsilon(1e-8).init(),
            ),
        );
    }

    #[test]
    fn adam_with_l2_decay_gives_burns_bits() {
        assert_same_bits(
            "Adam with L2 decay",
            trajectories(
                FusedAdamConfig::new().with_weight_decay(0.1).init(),
                AdamConfig::new()
                    .with_weight_decay(Some(WeightDecayConfig::new(0.1)))
                    .init(),
            ),
        );
    }

    #[test]
    fn adamw_gives_burns_bits_with_and_without_decay() {
        for decay in [1e-2, 0.0] {
            assert_same_bits(
                &format!("AdamW, decay {decay}"),
                trajectories(
                    FusedAdamConfig::new()
                        .with_beta_2(0.99)
                        .with_weight_decay(decay)
                        .with_decoupled(true)
                        .init(),
                    AdamWConfig::new()
                        .with_beta_2(0.99)
                        .with_weight_decay(decay)
                        .init(),
                ),
            );
        }
    }

    #[test]
    fn a_wrong_bias_correction_would_show() {
        // The comparison can fail: one step of Adam against AdamW (other arithmetic) differs.
        let runs = trajectories(
            FusedAdamConfig::new().init(),
            AdamWConfig::new().with_weight_decay(0.0).init(),
        );
        assert!(runs.iter().any(|(a, b)| a != b));
    }

    #[test]
    fn its_state_is_burns_and_resumes_either_way() {
        // Three steps with the fused optimiser, its state saved, then three more with burn's
        // optimiser loaded from it, against six with burn's throughout.
        let device = Device::flex().autodiff();
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("optim.bpk");
        let (mut a, mut b) = (net(&device), net(&device));
        let mut fused = FusedAdamConfig::new().init();
        let mut reference = AdamConfig::new().init();
        for step in 0..6 {
            if step == 3 {
                fused.save(&file).unwrap();
                fused = AdamConfig::new().init().load(&file).unwrap();
            }
            let grads_a = GradientsParams::from_grads(loss(&a, step, &device).backward(), &a);
            let grads_b = GradientsParams::from_grads(loss(&b, step, &device).backward(), &b);
            a = fused.step(1e-2, a, grads_a);
            b = reference.step(1e-2, b, grads_b);
        }
        assert_eq!(bits(&a.valid()), bits(&b.valid()));
    }
}
