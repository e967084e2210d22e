//! The measurements: env steps/s, ms per training step, the cost of one evaluation.

use std::hint::black_box;
use std::time::Instant;

use anyhow::{Context, Result};
use qtbench_agent::precision::MatmulPrecision;
use qtbench_agent::{
    evaluate, evaluate_actor, CqlConfig, CqlTrainer, DeviceChoice, EvalConfig, IqlConfig,
    IqlTrainer, Method, QtConfig, QtTrainer, SamplerConfig, Selection, StateNormalizer,
    Td3BcConfig, Td3BcTrainer, TransitionSampler, WindowSampler,
};
use qtbench_agent::{EvalResult, StatePolicy};
use qtbench_envs::maze2d::{implicit_damped_velocity, ACTUATOR_GEAR, DT, LAYOUT_NAMES, MAX_SPEED};
use qtbench_envs::EnvError;
use qtbench_envs::{make_maze2d, Env};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::anchors::Anchors;
use super::fma_peak::{self, FmaPeak};

/// Best steps/s over `repeats` runs of `run(steps)`.
pub(crate) fn best_rate(steps: usize, repeats: usize, mut run: impl FnMut(usize)) -> f64 {
    (0..repeats.max(1))
        .map(|_| {
            let start = Instant::now();
            run(steps);
            steps as f64 / start.elapsed().as_secs_f64()
        })
        .fold(0.0, f64::max)
}

pub(crate) fn random_actions(n: usize) -> Vec<[f32; 2]> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    (0..n)
        .map(|_| [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)])
        .collect()
}

/// Measurement rounds beside the anchors: each prints its own same-run ratio.
pub(crate) const ANCHOR_ROUNDS: usize = 2;

pub(crate) fn bench_envs(
    steps: usize,
    repeats: usize,
    only: &str,
    anchors: Option<&Anchors>,
) -> Result<()> {
    let actions = random_actions(4096);
    // Baseline: the same MuJoCo update without physics engine or collisions, a floor for the
    // per-step cost of the arithmetic alone.
    let baseline = best_rate(steps, repeats, |n| {
        let mut s = [0.0f32; 4];
        for t in 0..n {
            let a = actions[t % actions.len()];
            for axis in 0..2 {
                let v = s[2 + axis].clamp(-MAX_SPEED, MAX_SPEED);
                let v = implicit_damped_velocity(v, ACTUATOR_GEAR * a[axis]);
                s[2 + axis] = v;
                s[axis] += DT * v;
            }
            black_box(&s);
        }
    });
    println!("{:<26} {:>12} {:>10}", "env", "steps/s", "µs/step");
    println!(
        "{:<26} {:>12.0} {:>10.3}",
        "baseline (no physics)",
        baseline,
        1e6 / baseline
    );
    for name in LAYOUT_NAMES {
        let id = format!(
            "maze2d-{name}-v{}",
            qtbench_envs::maze2d::MazeLayout::by_name(name)
                .expect("layout")
                .version
        );
        if !id.contains(only) {
            continue;
        }
        let mut env = make_maze2d(&id)?;
        env.reset(Some(0));
        let mut measure = || {
            best_rate(steps, repeats, |n| {
                for t in 0..n {
                    let step = env.step(&actions[t % actions.len()]).expect("valid action");
                    if step.truncated {
                        env.reset(None);
                    }
                    black_box(&step);
                }
            })
        };
        match anchors {
            None => {
                let rate = measure();
                println!(
                    "{:<26} {:>12.0} {:>10.3}   {:.1}x slower than baseline",
                    id,
                    rate,
                    1e6 / rate,
                    baseline / rate
                );
            }
            Some(anchors) => {
                for round in 1..=ANCHOR_ROUNDS {
                    let rate = measure();
                    let anchor = anchors.env_rate("point-umaze", 20_000)?;
                    println!(
                        "{:<26} {:>12.0} {:>10.3}   round {round}: {:.2}x D4RL's point model stepped from Python in MuJoCo ({anchor:.0}/s, same run)",
                        id,
                        rate,
                        1e6 / rate,
                        rate / anchor
                    );
                }
            }
        }
    }
    bench_locomotion(steps / 4, repeats, only, anchors)
}

/// Each body and the Gymnasium MuJoCo environment it re-creates (the anchor).
pub(crate) const BODIES: [(&str, &str); 3] = [
    ("hopper-like-v0", "Hopper-v5"),
    ("halfcheetah-like-v0", "HalfCheetah-v5"),
    ("walker2d-like-v0", "Walker2d-v5"),
];

pub(crate) fn bench_locomotion(
    steps: usize,
    repeats: usize,
    only: &str,
    anchors: Option<&Anchors>,
) -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (id, gymnasium) in BODIES {
        if !id.contains(only) {
            continue;
        }
        let mut env = qtbench_envs::make_locomotion(id)?;
        let dim = env.action_space().dim();
        let actions: Vec<Vec<f32>> = (0..4096)
            .map(|_| (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect())
            .collect();
        env.reset(Some(0));
        let mut episodes = 0usize;
        let mut measure = || {
            best_rate(steps, repeats, |n| {
                for t in 0..n {
                    let step = env.step(&actions[t % actions.len()]).expect("valid action");
                    if step.terminated || step.truncated {
                        env.reset(None);
                        episodes += 1;
                    }
                    black_box(&step);
                }
            })
        };
        let mut rows = Vec::new();
        match anchors {
            None => rows.push((measure(), String::new())),
            Some(anchors) => {
                for round in 1..=ANCHOR_ROUNDS {
                    let rate = measure();
                    let anchor = anchors.env_rate(gymnasium, steps.min(50_000))?;
                    let physics = anchors.rollout_rate(gymnasium, steps.clamp(1000, 50_000))?;
                    rows.push((
                        rate,
                        format!(
                            "round {round}: {:.2}x Gymnasium {gymnasium} ({anchor:.0}/s), {:.2}x its \
                             MuJoCo model in C (mujoco.rollout, {physics:.0}/s), same run; ",
                            rate / anchor,
                            rate / physics
                        ),
                    ));
                }
            }
        }
        let physics = env.task().physics;
        let measured = rows.len();
        for (rate, ratio) in rows {
            println!(
                "{:<26} {:>12.0} {:>10.3}   {ratio}{} rapier step(s) x {} substeps x {} PGS passes per env step, mean episode {:.0} steps",
                id,
                rate,
                1e6 / rate,
                physics.steps_per_control,
                physics.solver_iterations,
                physics.pgs_iterations,
                (steps * repeats.max(1) * measured) as f64 / episodes.max(1) as f64,
            );
        }
    }
    Ok(())
}

/// Config A or B of the training benchmark, on maze2d's dimensions (state 4, action 2).
pub(crate) fn bench_config(name: &str) -> Result<QtConfig> {
    if name == "paper" {
        // The paper preset: d 256, 4 layers, 4 heads, K 20, batch 256, critics 3×256.
        return Ok(QtConfig::for_method(Method::Qt)
            .with_ema_start(0)
            .with_ema_every(1));
    }
    let (hidden, layers, context) = match name {
        "a" => (128, 3, 20),
        "b" => (64, 2, 10),
        other => anyhow::bail!("unknown config `{other}`; known: a, b, paper, cql, td3bc, iql"),
    };
    Ok(QtConfig::cpu_small(Method::Qt)
        .with_hidden(hidden)
        .with_layers(layers)
        .with_heads(1)
        .with_context(context)
        .with_critic_hidden(hidden)
        .with_batch_size(64)
        .with_ema_start(0)
        .with_ema_every(1))
}

/// FLOPs of one full QT step, matmuls only (2·m·n·k each), as `(model, executed)`: the model
/// count is what the official code computes (every token through every block); the executed
/// count is this implementation's, whose last block runs queries and MLP on the state tokens
/// only. The policy runs 4 forwards' worth (EMA forward, online forward + backward ≈ 3×), one
/// critic 12 forwards' worth (twin targets 2, twin regression forward + backward 6, the actor's
/// Q1 and Q2 forward + backward 4).
pub(crate) fn step_flops(c: &QtConfig, state_dim: usize, action_dim: usize) -> (f64, f64) {
    let (b, k, h) = (c.batch_size as f64, c.context as f64, c.hidden as f64);
    let t = 3.0 * k;
    let per_layer = 24.0 * t * h * h + 4.0 * t * t * h;
    // Keys and values for every token; queries, output projection and MLP for the K state
    // tokens.
    let last_layer = 4.0 * t * h * h + 20.0 * k * h * h + 4.0 * k * t * h;
    let embed = 2.0 * k * h * (1.0 + state_dim as f64 + action_dim as f64)
        + 2.0 * k * h * action_dim as f64;
    let layers = c.layers as f64;
    let policy = b * (layers * per_layer + embed);
    let policy_executed = b * ((layers - 1.0) * per_layer + last_layer + embed);
    let w = c.critic_hidden as f64;
    let critic_one = 2.0
        * b
        * k
        * ((state_dim + action_dim) as f64 * w + (c.critic_layers as f64 - 1.0) * w * w + w);
    (
        4.0 * policy + 12.0 * critic_one,
        4.0 * policy_executed + 12.0 * critic_one,
    )
}

/// FLOPs of one full CQL step, matmuls only (2·m·n·k each): the critics see the data action
/// and 3n sampled actions per state in one pass (forward + backward, 3 passes' worth), the
/// target critics the next state, the frozen critics the policy's action (forward + input
/// gradient, 2 passes' worth); the actor runs forward + backward on s and two inference
/// forwards (s and s′).
pub(crate) fn cql_step_flops(c: &CqlConfig, state_dim: usize, action_dim: usize) -> f64 {
    let (b, h, n) = (c.batch_size as f64, c.hidden as f64, c.n_actions as f64);
    let (s, a) = (state_dim as f64, action_dim as f64);
    let critic_row = 2.0 * ((s + a) * h + (c.critic_layers as f64 - 1.0) * h * h + h);
    let actor_row = 2.0 * (s * h + (c.actor_layers as f64 - 1.0) * h * h + h * 2.0 * a);
    let critics = 2.0 * critic_row * (3.0 * b * (1.0 + 3.0 * n) + b + 2.0 * b);
    critics + actor_row * (3.0 * b + 2.0 * b)
}

/// GFLOP/s of burn's matmul on this thread count, best of 5: the [31·256, 256] × [256, 256]
/// product that dominates a CQL step, as the machine's practical GEMM peak for its shapes.
pub(crate) fn gemm_peak(device: &burn::tensor::Device) -> f64 {
    let (m, k, n) = (31 * 256, 256, 256);
    let x = burn::tensor::Tensor::<2>::ones([m, k], device);
    let w = burn::tensor::Tensor::<2>::ones([k, n], device);
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let start = Instant::now();
        for _ in 0..10 {
            // Reading back one element waits for the product without timing a copy of it.
            black_box(x.clone().matmul(w.clone()).slice([0..1, 0..1]).into_data());
        }
        best = best.min(start.elapsed().as_secs_f64() / 10.0);
    }
    2.0 * (m * k * n) as f64 / best / 1e9
}

/// FLOPs of one TD3+BC step averaged over its two-step cycle, matmuls only: both critics
/// forward + backward on (s, a) and the target critics on (s′, a′), the target actor on s′; every
/// 2nd step the actor forward + backward and Q1 forward + input gradient on (s, π(s)).
pub(crate) fn td3bc_step_flops(c: &Td3BcConfig, state_dim: usize, action_dim: usize) -> f64 {
    let (b, h, l) = (c.batch_size as f64, c.hidden as f64, c.hidden_layers as f64);
    let (s, a) = (state_dim as f64, action_dim as f64);
    let critic_row = 2.0 * ((s + a) * h + (l - 1.0) * h * h + h);
    let actor_row = 2.0 * (s * h + (l - 1.0) * h * h + h * a);
    let every = c.policy_freq as f64;
    critic_row * b * (2.0 * 3.0 + 2.0 + 2.0 / every) + actor_row * b * (1.0 + 3.0 / every)
}

/// FLOPs of one IQL step, matmuls only: V on s′ and forward + backward on s, the target
/// critics and both critics forward + backward on (s, a), the actor forward + backward.
pub(crate) fn iql_step_flops(c: &IqlConfig, state_dim: usize, action_dim: usize) -> f64 {
    let (b, h, l) = (c.batch_size as f64, c.hidden as f64, c.hidden_layers as f64);
    let (s, a) = (state_dim as f64, action_dim as f64);
    let critic_row = 2.0 * ((s + a) * h + (l - 1.0) * h * h + h);
    let value_row = 2.0 * (s * h + (l - 1.0) * h * h + h);
    let actor_row = 2.0 * (s * h + (l - 1.0) * h * h + h * a);
    critic_row * b * (2.0 + 2.0 * 3.0) + value_row * b * 4.0 + actor_row * b * 3.0
}

/// `batches` random batches of `size` transitions on walker2d-like dimensions (state 17,
/// action 6), for the Markovian methods' step timings.
fn random_batches(batches: usize, size: usize) -> Vec<qtbench_agent::TransitionBatch> {
    let (s, a) = (17, 6);
    let mut data = qtbench_datasets::Transitions::new(s, a);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for t in 0..10_000 {
        data.observations
            .extend((0..s).map(|_| rng.random_range(-1.0f32..1.0)));
        data.next_observations
            .extend((0..s).map(|_| rng.random_range(-1.0f32..1.0)));
        data.actions
            .extend((0..a).map(|_| rng.random_range(-1.0f32..1.0)));
        data.rewards.push(rng.random_range(0.0..1.0));
        data.terminals.push(t % 1000 == 999);
        data.timeouts.push(false);
        data.goal_switches.push(false);
    }
    let sampler = TransitionSampler::new(&data, false);
    (0..batches)
        .map(|_| sampler.sample(&mut rng, size))
        .collect()
}

/// Time of `step` over `batches` after its first `warmup` (untimed).
fn time_steps(
    batches: &[qtbench_agent::TransitionBatch],
    warmup: usize,
    mut step: impl FnMut(&qtbench_agent::TransitionBatch),
) -> std::time::Duration {
    batches[..warmup].iter().for_each(&mut step);
    let start = Instant::now();
    batches[warmup..].iter().for_each(&mut step);
    start.elapsed()
}

/// ms per step of TD3+BC or IQL at CORL's defaults (2×256 networks, batch 256; state 17,
/// action 6), printed as `train_one` prints; an even step count covers whole TD3+BC cycles.
pub(crate) fn train_one_markovian(
    name: &str,
    steps: usize,
    device: &burn::tensor::Device,
) -> Result<()> {
    let (s, a) = (17, 6);
    let steps = steps + steps % 2;
    let (elapsed, flops) = if name == "td3bc" {
        let config = Td3BcConfig::new();
        let batches = random_batches(steps + 4, config.batch_size);
        let mut trainer = Td3BcTrainer::new(config.clone(), s, a, device);
        let elapsed = time_steps(&batches, 4, |b| {
            black_box(trainer.train_step(b));
        });
        (elapsed, td3bc_step_flops(&config, s, a))
    } else {
        let config = IqlConfig::new();
        let batches = random_batches(steps + 4, config.batch_size);
        let mut trainer = IqlTrainer::new(config.clone(), s, a, device);
        let elapsed = time_steps(&batches, 4, |b| {
            black_box(trainer.train_step(b));
        });
        (elapsed, iql_step_flops(&config, s, a))
    };
    let ms = elapsed.as_secs_f64() * 1e3 / steps as f64;
    println!("{ms} {flops} {flops} {}", gemm_peak(device));
    Ok(())
}

pub(crate) fn train_one_cql(steps: usize, device: &burn::tensor::Device) -> Result<()> {
    let (s, a) = (17, 6);
    let config = CqlConfig::new();
    let batches = random_batches(steps + 3, config.batch_size);
    let mut trainer = CqlTrainer::new(config.clone(), s, a, device);
    let elapsed = time_steps(&batches, 3, |b| {
        black_box(trainer.train_step(b));
    });
    let ms = elapsed.as_secs_f64() * 1e3 / steps as f64;
    let flops = cql_step_flops(&config, s, a);
    println!("{ms} {flops} {flops} {}", gemm_peak(device));
    Ok(())
}

pub(crate) fn train_one(name: &str, steps: usize, device: &burn::tensor::Device) -> Result<()> {
    if name == "cql" {
        return train_one_cql(steps, device);
    }
    if name == "td3bc" || name == "iql" {
        return train_one_markovian(name, steps, device);
    }
    let config = bench_config(name)?.placed_on_host(qtbench_agent::devices::is_host(device));
    let mut data = qtbench_datasets::Transitions::new(4, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut ranges = Vec::new();
    for _ in 0..50 {
        let start = data.len();
        for _ in 0..100 {
            let o: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            data.observations.extend(o);
            data.next_observations.extend(o);
            data.actions
                .extend([rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]);
            data.rewards.push(rng.random_range(0.0..1.0));
            data.terminals.push(false);
            data.timeouts.push(false);
            data.goal_switches.push(false);
        }
        ranges.push(start..data.len());
    }
    let mut sampler = WindowSampler::from_transitions(
        &data,
        ranges,
        SamplerConfig {
            context: config.context,
            rtg_scale: 10.0,
            max_timestep: config.max_timestep,
            timeouts_are_terminal: false,
        },
        0,
    );
    let batches: Vec<_> = (0..steps + 3)
        .map(|_| sampler.sample(config.batch_size))
        .collect();
    let mut trainer = QtTrainer::new(config.clone(), 4, 2, device);
    for b in &batches[..3] {
        trainer.train_step(b);
    }
    let start = Instant::now();
    for b in &batches[3..] {
        black_box(trainer.train_step(b));
    }
    let ms = start.elapsed().as_secs_f64() * 1e3 / steps as f64;
    let (model, executed) = step_flops(&config, 4, 2);
    println!("{ms} {model} {executed} {}", gemm_peak(device));
    Ok(())
}

/// What `bench train` measures against: glibc's allocator defaults, kernels called from outside
/// rayon's pool, burn's tensor ops in place of the fused kernels (beside the fused kernels, in
/// every round), and the linear layers' precisions (each in every round).
pub(crate) struct Baselines {
    pub malloc_defaults: bool,
    pub outside_pool: bool,
    pub compare_kernels: bool,
    pub precisions: Vec<MatmulPrecision>,
}

/// One measurement of a round: burn's ops (f32) or the fused kernels at a precision.
#[derive(Clone, Copy, PartialEq)]
struct Variant {
    reference_kernels: bool,
    precision: MatmulPrecision,
}

/// A round's measurements in order: burn's ops first (with --compare-kernels), then the fused
/// kernels at each precision asked for.
fn variants(baselines: &Baselines) -> Vec<Variant> {
    let reference = Variant {
        reference_kernels: true,
        precision: MatmulPrecision::F32,
    };
    let fused = baselines.precisions.iter().map(|&precision| Variant {
        reference_kernels: false,
        precision,
    });
    baselines
        .compare_kernels
        .then_some(reference)
        .into_iter()
        .chain(fused)
        .collect()
}

/// One `train-one` child process's figures: ms per step, the model's and the executed FLOPs
/// per step, burn's GEMM rate.
fn measure_step(
    name: &str,
    threads: usize,
    steps: usize,
    device: DeviceChoice,
    baselines: &Baselines,
    variant: Variant,
) -> Result<(f64, f64, f64, f64)> {
    let exe = crate::provenance::this_binary()?;
    let steps = steps.to_string();
    let device_name = device.to_string();
    let mut args = vec!["train-one", "--config", name, "--steps", &steps];
    args.extend(["--device", &device_name]);
    if baselines.malloc_defaults {
        args.push("--malloc-defaults");
    }
    if baselines.outside_pool {
        args.push("--outside-pool");
    }
    if variant.reference_kernels {
        args.push("--reference-kernels");
    }
    let precision = variant.precision.to_string();
    args.extend(["--precision", &precision]);
    let out = std::process::Command::new(&exe)
        .args(args)
        .env("RAYON_NUM_THREADS", threads.to_string())
        .output()
        .with_context(|| format!("starting {} train-one", exe.display()))?;
    if !out.status.success() {
        anyhow::bail!("{}", String::from_utf8_lossy(&out.stderr));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let figures: Vec<f64> = text
        .split_whitespace()
        .map(|v| v.parse::<f64>())
        .collect::<Result<_, _>>()?;
    anyhow::ensure!(figures.len() == 4, "train-one printed {text:?}");
    Ok((figures[0], figures[1], figures[2], figures[3]))
}

pub(crate) fn bench_train(
    steps: usize,
    threads: &[usize],
    configs: &[String],
    baselines: &Baselines,
    device: DeviceChoice,
    anchors: Option<&Anchors>,
) -> Result<()> {
    let rounds = if anchors.is_some() || baselines.compare_kernels {
        ANCHOR_ROUNDS
    } else {
        1
    };
    println!("GFLOP/step: the model's count (every token through every block, as the official code computes it) / what this implementation executes; GFLOP/s: executed FLOPs per second");
    println!("GEMM peak: burn's [7936, 256] x [256, 256] matmul on the same threads, best of 5");
    if anchors.is_some() && device.is_host() {
        println!("FMA peak: this CPU's f32 multiply-adds on the same threads (independent chains in its widest vectors, best of 5), measured in every round beside the reference step");
    }
    println!(
        "{:<8} {:>7} {:>10} {:>9} {:>15} {:>9} {:>10}   same-run comparison",
        "config", "threads", "ms/step", "steps/s", "GFLOP/step", "GFLOP/s", "% of GEMM"
    );
    let variants = variants(baselines);
    for name in configs {
        for &n in threads {
            for round in 1..=rounds {
                // The step before this one in the round, for each variant's ratio to it.
                let mut before: Option<(Variant, f64)> = None;
                for &variant in &variants {
                    let (ms, model, executed, peak) =
                        measure_step(name, n, steps, device, baselines, variant)?;
                    let precision = variant.precision;
                    let mut comparison = match before {
                        _ if variant.reference_kernels => {
                            format!("round {round}: burn's tensor ops")
                        }
                        Some((previous, theirs)) => {
                            let against = if previous.reference_kernels {
                                "burn's tensor ops".to_string()
                            } else {
                                format!("the fused step at {}", previous.precision)
                            };
                            format!(
                                "round {round}: fused kernels at {precision}, {:.2}x {against}",
                                theirs / ms
                            )
                        }
                        None => format!("round {round}: fused kernels at {precision}"),
                    };
                    before = Some((variant, ms));
                    // The reference step right after ours (the fused one), on the same threads
                    // and at the same precision.
                    if let (Some(anchors), false) = (anchors, variant.reference_kernels) {
                        // A bf16 product is bounded by other instructions than f32 FMAs.
                        let fma_peak = (device.is_host() && precision == MatmulPrecision::F32)
                            .then(|| fma_peak::measure(n))
                            .flatten();
                        let anchor = anchor_comparison(
                            anchors,
                            name,
                            n,
                            precision,
                            (ms, executed, peak),
                            fma_peak,
                        )?;
                        comparison = format!("{comparison}; {anchor}");
                    }
                    let rate = executed / 1e9 / (ms / 1e3);
                    println!(
                        "{:<8} {:>7} {:>10.1} {:>9.2} {:>15} {:>9.1} {:>9.0}%   {comparison}",
                        name,
                        n,
                        ms,
                        1e3 / ms,
                        format!("{:.2} / {:.2}", model / 1e9, executed / 1e9),
                        rate,
                        100.0 * rate / peak
                    );
                }
            }
        }
    }
    Ok(())
}

/// The reference implementation's step on the same threads, run now, beside ours (`ms`).
fn anchor_comparison(
    anchors: &Anchors,
    name: &str,
    threads: usize,
    precision: MatmulPrecision,
    (ms, executed, peak): (f64, f64, f64),
    fma_peak: Option<FmaPeak>,
) -> Result<String> {
    let (theirs, their_gemm) = anchors.train_step(name, threads, precision)?;
    let what = match name {
        "cql" => "CORL CQL",
        "td3bc" => "CORL TD3+BC",
        "iql" => "CORL IQL",
        _ => "official QT",
    };
    // PyTorch's GEMM beside burn's: the step's floor is its FLOPs at the GEMM rate, so this
    // bounds the ratio any element-wise work can reach.
    let kernels = their_gemm
        .map(|g| {
            format!(
                "; GEMM {peak:.0} vs PyTorch's {g:.0} GFLOP/s; at burn's GEMM rate with no other work the step would be {:.2}x",
                theirs / (executed / 1e9 / peak * 1e3)
            )
        })
        .unwrap_or_default();
    // The same bound at the CPU's multiply-add peak: beyond it no f32 kernel can take the step.
    let ceiling = fma_peak
        .map(|p| {
            format!(
                "; at the CPU's f32 FMA peak ({:.0} GFLOP/s, {}) with no other work the step would be {:.2}x",
                p.gflops,
                p.instructions,
                theirs / (executed / 1e9 / p.gflops * 1e3)
            )
        })
        .unwrap_or_default();
    let autocast = match precision {
        MatmulPrecision::F32 => "",
        MatmulPrecision::Bf16 => " under bf16 autocast",
    };
    Ok(format!(
        "{:.2}x {what} in PyTorch{autocast} on {} ({theirs:.1} ms/step, same run{kernels}{ceiling})",
        theirs / ms,
        anchors.train_device()?
    ))
}

pub(crate) fn bench_eval(episodes: usize, device: &burn::tensor::Device) -> Result<()> {
    qtbench_agent::keep_freed_tensor_memory();
    let device = device.clone();
    let config = QtConfig::cpu_small(Method::Qt);
    let env_id = "maze2d-umaze-v1";
    let env = qtbench_envs::make(env_id)?;
    let (s, a) = (env.observation_dim(), env.action_space().dim());
    let policy = config.policy_config(s, a).init(&device);
    let critic = config.critic_config(s, a).init(&device);
    let normalizer = StateNormalizer {
        mean: vec![0.0; s],
        std: vec![1.0; s],
    };
    let reference = qtbench_datasets::ReferenceScores {
        random: 0.0,
        expert: 1.0,
        episodes: 1,
        seed: 0,
    };
    let eval_config = |episodes: usize, seed: u64| EvalConfig {
        env_id: env_id.to_string(),
        episodes,
        seed,
        context: config.context,
        max_timestep: config.max_timestep,
        rtg_targets: config.rtg_targets.clone(),
        rtg_scale: config.rtg_scale,
        selection: Selection::Argmax,
        delayed_reward: false,
    };
    println!(
        "{env_id}, {episodes} episodes to the step limit, small preset (untrained)\n{:<28} {:>10} {:>12} {:>14} {:>9} {:>13}",
        "method", "env steps", "batched ms", "one-by-one ms", "speed-up", "ms / episode"
    );
    let print = |label: &str, steps: usize, batched: f64, alone: f64| {
        println!(
            "{:<28} {:>10} {:>12.1} {:>14.1} {:>8.2}x {:>13.2}",
            label,
            steps,
            batched,
            alone,
            alone / batched,
            batched / episodes.max(1) as f64
        );
    };
    // QT: every candidate RTG is a row and the critic picks; DT: one row per episode.
    for (label, with_critic) in [
        ("QT (6 candidates, critic)", true),
        ("DT (1 candidate)", false),
    ] {
        let eval = |episodes: usize, seed: u64| {
            let critic = with_critic.then_some(&critic);
            let c = eval_config(episodes, seed);
            evaluate(
                &policy,
                critic,
                &normalizer,
                &reference,
                &c,
                &device,
                |_, _| {},
            )
        };
        let (together, batched, alone) = time_both(episodes, eval)?;
        print(label, together.episode_lengths.iter().sum(), batched, alone);
    }
    // The one-step methods: their actors on the normalised state, one row per episode.
    // The small preset's sizes (2×64 or 3×64 networks, batch 64).
    let (hidden, batch) = (64, 64);
    let cql = CqlTrainer::new(
        CqlConfig::new().with_hidden(hidden).with_batch_size(batch),
        s,
        a,
        &device,
    )
    .inference_models()
    .0;
    let td3bc = Td3BcTrainer::new(
        Td3BcConfig::new()
            .with_hidden(hidden)
            .with_batch_size(batch),
        s,
        a,
        &device,
    )
    .inference_models()
    .0;
    let iql = IqlTrainer::new(
        IqlConfig::new().with_hidden(hidden).with_batch_size(batch),
        s,
        a,
        &device,
    )
    .inference_models()
    .0;
    let cql = actor_evaluation(&cql, &normalizer, &reference, &eval_config, &device);
    let td3bc = actor_evaluation(&td3bc, &normalizer, &reference, &eval_config, &device);
    let iql = actor_evaluation(&iql, &normalizer, &reference, &eval_config, &device);
    let actors: [(&str, &EpisodesEval); 3] = [
        ("CQL (tanh-Gaussian actor)", &cql),
        ("TD3+BC (deterministic actor)", &td3bc),
        ("IQL (Gaussian actor)", &iql),
    ];
    for (label, eval) in actors {
        let (together, batched, alone) = time_both(episodes, eval)?;
        print(label, together.episode_lengths.iter().sum(), batched, alone);
    }
    Ok(())
}

/// `actor`'s evaluation of (episodes, first reset seed) under `config`.
fn actor_evaluation<'a>(
    actor: &'a impl StatePolicy,
    normalizer: &'a StateNormalizer,
    reference: &'a qtbench_datasets::ReferenceScores,
    config: &'a dyn Fn(usize, u64) -> EvalConfig,
    device: &'a burn::tensor::Device,
) -> impl Fn(usize, u64) -> Result<EvalResult, EnvError> + 'a {
    move |episodes, seed| {
        let c = config(episodes, seed);
        evaluate_actor(actor, normalizer, reference, &c, device, |_, _| {})
    }
}

/// An evaluation of (episodes, first reset seed).
type EpisodesEval<'a> = dyn Fn(usize, u64) -> Result<EvalResult, EnvError> + 'a;

/// `eval` of all `episodes` in one batched call, then one episode a call: (the batched
/// result, its ms, the one-by-one ms).
fn time_both(
    episodes: usize,
    eval: impl Fn(usize, u64) -> Result<EvalResult, EnvError>,
) -> Result<(EvalResult, f64, f64)> {
    let start = Instant::now();
    let together = eval(episodes, 0)?;
    let batched = start.elapsed().as_secs_f64() * 1e3;
    let start = Instant::now();
    for e in 0..episodes {
        black_box(eval(1, e as u64)?);
    }
    let alone = start.elapsed().as_secs_f64() * 1e3;
    Ok((together, batched, alone))
}
