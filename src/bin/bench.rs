//! `bench`: throughput benchmarks, each beside a baseline measured in the same run.

use std::hint::black_box;
use std::time::Instant;

use anyhow::Result;
use clap::{Parser, Subcommand};
use qtbench_agent::{
    evaluate, EvalConfig, Method, QtConfig, QtTrainer, SamplerConfig, Selection, StateNormalizer,
    WindowSampler,
};
use qtbench_envs::maze2d::{implicit_damped_velocity, ACTUATOR_GEAR, DT, LAYOUT_NAMES, MAX_SPEED};
use qtbench_envs::{make_maze2d, Env};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Measure qtbench's throughput on this machine (single thread).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(Debug, Subcommand)]
enum What {
    /// Environment steps per second for every maze and locomotion body, through `Env::step`
    /// with random actions and resets, beside a collision-free point-mass baseline (mazes) and
    /// Gymnasium MuJoCo anchors measured on this machine (bodies).
    Envs {
        /// Steps per measurement.
        #[arg(long, default_value_t = 1_000_000)]
        steps: usize,
        /// Measurements per environment; the best is reported.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Measure only the environments whose id contains this text (e.g. `cheetah`, to
        /// profile one body).
        #[arg(long)]
        only: Option<String>,
    },
    /// Milliseconds per full QT training step (EMA-policy forward, critic update, actor update,
    /// target updates) for configs A (d 128, 3 layers, K 20) and B (d 64, 2 layers, K 10),
    /// batch 64, 1 head, critic width d, on 1 and 2 threads.
    Train {
        /// Timed steps per measurement (after 3 warm-up steps).
        #[arg(long, default_value_t = 20)]
        steps: usize,
        /// Thread counts to measure (each in a child process with RAYON_NUM_THREADS set).
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Configs to measure.
        #[arg(long, value_delimiter = ',', default_value = "a,b")]
        configs: Vec<String>,
        /// Leave glibc's allocator thresholds at their defaults (the baseline of
        /// `keep_freed_tensor_memory`, which `train` applies).
        #[arg(long)]
        malloc_defaults: bool,
        /// Call the tensor kernels from the main thread, outside rayon's pool (the baseline of
        /// `on_tensor_threads`, which `train` applies).
        #[arg(long)]
        outside_pool: bool,
    },
    /// Cost of one evaluation (all episodes × all candidate RTGs stepped together, one batched
    /// policy and critic pass per env step) beside the same episodes evaluated one at a time,
    /// with the small preset's network (untrained) on maze2d-umaze.
    Eval {
        /// Episodes per evaluation.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
    },
    /// One measurement of `train` in this process (used by `train`).
    #[command(hide = true)]
    TrainOne {
        #[arg(long)]
        config: String,
        #[arg(long)]
        steps: usize,
        #[arg(long)]
        malloc_defaults: bool,
        #[arg(long)]
        outside_pool: bool,
    },
}

fn main() -> Result<()> {
    match Args::parse().what {
        What::Envs {
            steps,
            repeats,
            only,
        } => bench_envs(steps, repeats, only.as_deref().unwrap_or("")),
        What::Train {
            steps,
            threads,
            configs,
            malloc_defaults,
            outside_pool,
        } => bench_train(steps, &threads, &configs, malloc_defaults, outside_pool),
        What::Eval { episodes } => qtbench_agent::on_tensor_threads(|| bench_eval(episodes)),
        What::TrainOne {
            config,
            steps,
            malloc_defaults,
            outside_pool,
        } => {
            if !malloc_defaults {
                qtbench_agent::keep_freed_tensor_memory();
            }
            if outside_pool {
                train_one(&config, steps)
            } else {
                qtbench_agent::on_tensor_threads(|| train_one(&config, steps))
            }
        }
    }
}

/// Best steps/s over `repeats` runs of `run(steps)`.
fn best_rate(steps: usize, repeats: usize, mut run: impl FnMut(usize)) -> f64 {
    (0..repeats.max(1))
        .map(|_| {
            let start = Instant::now();
            run(steps);
            steps as f64 / start.elapsed().as_secs_f64()
        })
        .fold(0.0, f64::max)
}

fn random_actions(n: usize) -> Vec<[f32; 2]> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    (0..n)
        .map(|_| [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)])
        .collect()
}

fn bench_envs(steps: usize, repeats: usize, only: &str) -> Result<()> {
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
        let rate = best_rate(steps, repeats, |n| {
            for t in 0..n {
                let step = env.step(&actions[t % actions.len()]).expect("valid action");
                if step.truncated {
                    env.reset(None);
                }
                black_box(&step);
            }
        });
        println!(
            "{:<26} {:>12.0} {:>10.3}   {:.1}x slower than baseline",
            env.id(),
            rate,
            1e6 / rate,
            baseline / rate
        );
    }
    bench_locomotion(steps / 4, repeats, only)
}

/// Gymnasium MuJoCo env steps/s measured on this machine (idle, single thread): the anchors
/// the locomotion bodies are compared with.
const GYMNASIUM_ANCHORS: [(&str, f64); 3] = [
    ("hopper-like-v0", 4_200.0),
    ("halfcheetah-like-v0", 7_300.0),
    ("walker2d-like-v0", 4_700.0),
];

fn bench_locomotion(steps: usize, repeats: usize, only: &str) -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (id, anchor) in GYMNASIUM_ANCHORS {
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
        let rate = best_rate(steps, repeats, |n| {
            for t in 0..n {
                let step = env.step(&actions[t % actions.len()]).expect("valid action");
                if step.terminated || step.truncated {
                    env.reset(None);
                    episodes += 1;
                }
                black_box(&step);
            }
        });
        let physics = env.task().physics;
        println!(
            "{:<26} {:>12.0} {:>10.3}   {:.2}x Gymnasium MuJoCo ({anchor:.0}/s); {} rapier step(s) x {} substeps x {} PGS passes per env step, mean episode {:.0} steps",
            id,
            rate,
            1e6 / rate,
            rate / anchor,
            physics.steps_per_control,
            physics.solver_iterations,
            physics.pgs_iterations,
            (steps * repeats.max(1)) as f64 / episodes.max(1) as f64,
        );
    }
    Ok(())
}

/// Config A or B of the training benchmark, on maze2d's dimensions (state 4, action 2).
fn bench_config(name: &str) -> Result<QtConfig> {
    let (hidden, layers, context) = match name {
        "a" => (128, 3, 20),
        "b" => (64, 2, 10),
        other => anyhow::bail!("unknown config `{other}`; known: a, b"),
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
fn step_flops(c: &QtConfig, state_dim: usize, action_dim: usize) -> (f64, f64) {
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

fn train_one(name: &str, steps: usize) -> Result<()> {
    let config = bench_config(name)?;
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
    let mut trainer = QtTrainer::new(config.clone(), 4, 2, &burn::tensor::Device::flex());
    for b in &batches[..3] {
        trainer.train_step(b);
    }
    let start = Instant::now();
    for b in &batches[3..] {
        black_box(trainer.train_step(b));
    }
    let ms = start.elapsed().as_secs_f64() * 1e3 / steps as f64;
    let (model, executed) = step_flops(&config, 4, 2);
    println!("{ms} {model} {executed}");
    Ok(())
}

/// The official PyTorch implementation's ms/step on this machine (issue anchors, idle
/// machine): (config, threads, ms).
const PYTORCH_ANCHORS: [(&str, usize, f64); 4] = [
    ("a", 1, 574.0),
    ("a", 2, 327.0),
    ("b", 1, 107.0),
    ("b", 2, 66.0),
];

fn bench_train(
    steps: usize,
    threads: &[usize],
    configs: &[String],
    malloc_defaults: bool,
    outside_pool: bool,
) -> Result<()> {
    let exe = std::env::current_exe()?;
    println!("GFLOP/step: the model's count (every token through every block, as the official code computes it) / what this implementation executes; GFLOP/s: executed FLOPs per second");
    println!(
        "{:<8} {:>7} {:>10} {:>9} {:>15} {:>9}   vs PyTorch",
        "config", "threads", "ms/step", "steps/s", "GFLOP/step", "GFLOP/s"
    );
    for name in configs {
        for &n in threads {
            let mut args = vec!["train-one", "--config", name];
            let steps = steps.to_string();
            args.extend(["--steps", &steps]);
            if malloc_defaults {
                args.push("--malloc-defaults");
            }
            if outside_pool {
                args.push("--outside-pool");
            }
            let out = std::process::Command::new(&exe)
                .args(args)
                .env("RAYON_NUM_THREADS", n.to_string())
                .output()?;
            if !out.status.success() {
                anyhow::bail!("{}", String::from_utf8_lossy(&out.stderr));
            }
            let text = String::from_utf8_lossy(&out.stdout);
            let mut it = text.split_whitespace().map(|v| v.parse::<f64>());
            let (ms, model, executed) = (
                it.next().unwrap()?,
                it.next().unwrap()?,
                it.next().unwrap()?,
            );
            let anchor = PYTORCH_ANCHORS
                .iter()
                .find(|(c, t, _)| c == name && *t == n)
                .map(|&(_, _, anchor)| {
                    format!("{:.2}x PyTorch speed ({anchor:.0} ms/step)", anchor / ms)
                })
                .unwrap_or_default();
            println!(
                "{:<8} {:>7} {:>10.1} {:>9.2} {:>15} {:>9.1}   {anchor}",
                name,
                n,
                ms,
                1e3 / ms,
                format!("{:.2} / {:.2}", model / 1e9, executed / 1e9),
                executed / 1e9 / (ms / 1e3)
            );
        }
    }
    Ok(())
}

fn bench_eval(episodes: usize) -> Result<()> {
    qtbench_agent::keep_freed_tensor_memory();
    let device = burn::tensor::Device::flex();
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
    println!(
        "{env_id}, {episodes} episodes to the step limit, small preset (untrained)\n{:<28} {:>10} {:>12} {:>14} {:>9}",
        "method", "env steps", "batched ms", "one-by-one ms", "speed-up"
    );
    // QT: every candidate RTG is a row and the critic picks; DT: one row per episode.
    for (label, with_critic) in [
        ("QT (6 candidates, critic)", true),
        ("DT (1 candidate)", false),
    ] {
        let eval = |episodes: usize, seed: u64| {
            let c = EvalConfig {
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
            let critic = with_critic.then_some(&critic);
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
        let start = Instant::now();
        let together = eval(episodes, 0)?;
        let batched = start.elapsed().as_secs_f64() * 1e3;
        let start = Instant::now();
        for e in 0..episodes {
            black_box(eval(1, e as u64)?);
        }
        let alone = start.elapsed().as_secs_f64() * 1e3;
        let steps: usize = together.episode_lengths.iter().sum();
        println!(
            "{:<28} {:>10} {:>12.1} {:>14.1} {:>8.2}x",
            label,
            steps,
            batched,
            alone,
            alone / batched
        );
    }
    Ok(())
}
