//! Helpers the agent's integration tests share.
#![allow(dead_code)]

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// Every float parameter of a module, flattened, in visiting order.
pub fn flat<M: Module>(module: &M) -> Vec<f32> {
    per_param(module).concat()
}

/// Each float parameter of a module as its own vector, in visiting order.
pub fn per_param<M: Module>(module: &M) -> Vec<Vec<f32>> {
    struct PerParam(Vec<Vec<f32>>);
    impl ModuleVisitor for PerParam {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0
                .push(param.val().into_data().try_to_vec::<f32>().unwrap());
        }
    }
    let mut out = PerParam(Vec::new());
    module.visit(&mut out);
    out.0
}

/// `work` on a rayon pool of `threads` threads (the tensor kernels split by its size).
pub fn on_threads<R: Send>(threads: usize, work: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(work)
}

/// The policy's (inference copy's) actions on `probe`, flat.
pub fn act_of(
    trainer: &qtbench_agent::QtTrainer,
    probe: &qtbench_agent::WindowBatch,
    device: &burn::tensor::Device,
) -> Vec<f32> {
    let (policy, _) = trainer.inference_models();
    qtbench_agent::BatchTensors::new(probe, device)
        .predict_with(&policy)
        .into_data()
        .try_to_vec::<f32>()
        .unwrap()
}

/// Reference scores (random 0, expert 100) under which an episode's normalised score is its
/// raw return, for evaluation tests that score untrained networks.
pub fn identity_reference() -> qtbench_datasets::ReferenceScores {
    qtbench_datasets::ReferenceScores {
        random: 0.0,
        expert: 100.0,
        episodes: 1,
        seed: 0,
    }
}

/// 40 trajectories of 12 steps in a 3-D state space; the behaviour action is a fixed linear
/// function of the state, the reward favours large first state components.
pub fn synthetic() -> (qtbench_datasets::Transitions, Vec<std::ops::Range<usize>>) {
    let mut data = qtbench_datasets::Transitions::new(3, 2);
    let mut ranges = Vec::new();
    for traj in 0..40 {
        let start = data.len();
        for t in 0..12 {
            let x = [
                (traj as f32 * 0.3 + t as f32 * 0.1).sin(),
                (t as f32 * 0.5).cos(),
                traj as f32 / 40.0,
            ];
            let a = [
                (0.8 * x[0] - 0.3 * x[1]).tanh(),
                (0.5 * x[2] + 0.2 * x[1]).tanh(),
            ];
            data.observations.extend(x);
            data.next_observations.extend(x);
            data.actions.extend(a);
            data.rewards.push(x[0] + 1.0);
            data.terminals.push(t == 11 && traj % 2 == 0);
            data.timeouts.push(t == 11 && traj % 2 == 1);
            data.goal_switches.push(false);
        }
        ranges.push(start..data.len());
    }
    (data, ranges)
}

/// The entries of a [64, 64] × [64, 64] product (large enough for the GEMM kernels), each the
/// sum of 64 products f32::MIN_POSITIVE × 1/128: MIN_POSITIVE / 2, subnormal, under IEEE; zero
/// when flushed.
pub fn subnormal_product(device: &burn::tensor::Device) -> Vec<f32> {
    use burn::tensor::TensorData;
    let n = 64;
    let tiny = Tensor::<2>::from_data(
        TensorData::new(vec![f32::MIN_POSITIVE; n * n], [n, n]),
        device,
    );
    let small = Tensor::<2>::from_data(TensorData::new(vec![1.0 / 128.0; n * n], [n, n]), device);
    tiny.matmul(small).into_data().try_to_vec::<f32>().unwrap()
}

/// A deterministic chain: state i/len of `len` steps, reward 1 per step whatever the action,
/// terminal at the end; `episodes` copies. The behaviour's actions spread over [0.2, 0.8] (a
/// single repeated action would leave an entropy-seeking policy no data to stay on).
pub fn chain(len: usize, episodes: usize) -> qtbench_datasets::Transitions {
    let mut data = qtbench_datasets::Transitions::new(1, 1);
    for e in 0..episodes {
        for t in 0..len {
            data.observations.push(t as f32 / len as f32);
            data.next_observations.push((t + 1) as f32 / len as f32);
            let spread = ((e * len + t) as f32 * 0.618_034).fract();
            data.actions.push(0.2 + 0.6 * spread);
            data.rewards.push(1.0);
            data.terminals.push(t + 1 == len);
            data.timeouts.push(false);
            data.goal_switches.push(false);
        }
    }
    data
}

/// A `rows × cols` tensor of `v` on the CPU.
pub fn t2(v: &[f32], rows: usize, cols: usize) -> Tensor<2> {
    Tensor::from_data(
        burn::tensor::TensorData::new(v.to_vec(), [rows, cols]),
        &burn::tensor::Device::flex(),
    )
}

/// `n` batches of `size` transitions from a fixed stream, the same in every test that asks.
pub fn fixed_batches(
    sampler: &qtbench_agent::TransitionSampler,
    n: usize,
    size: usize,
) -> Vec<qtbench_agent::TransitionBatch> {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
    (0..n).map(|_| sampler.sample(&mut rng, size)).collect()
}

/// Asserts that `values[t]` is within 10 % (+0.1) of the [`chain`]'s discounted return from
/// step t: what a value learnt on it must converge to, since its reward ignores the action.
pub fn assert_chain_returns(values: &[f32], gamma: f64, what: &str) {
    let len = values.len();
    for (t, v) in values.iter().enumerate() {
        let mc = (1.0 - gamma.powi((len - t) as i32)) / (1.0 - gamma);
        assert!(
            (*v as f64 - mc).abs() < 0.1 * mc + 0.1,
            "step {t}: {what} {v} vs return {mc}"
        );
    }
}

/// The chain's `len` states, Q at the data's mid action 0.5 and the actor's actions there.
pub fn chain_q_and_actions(
    sampler: &qtbench_agent::TransitionSampler,
    len: usize,
    actor: &impl qtbench_agent::StatePolicy,
    critic: &qtbench_agent::critic::TwinCritic,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let states = sampler.batch(&(0..len).collect::<Vec<_>>()).states;
    let q = critic
        .min_q(t2(&states, len, 1), t2(&vec![0.5; len], len, 1))
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let actions = actor
        .act(t2(&states, len, 1))
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    (states, q, actions)
}
