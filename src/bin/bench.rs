//! `bench`: throughput benchmarks, each beside a baseline measured in the same run.

use std::hint::black_box;
use std::time::Instant;

use anyhow::Result;
use clap::{Parser, Subcommand};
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
    /// Environment steps per second for every maze, through `Env::step` with random actions
    /// and resets at the time limit, beside a collision-free point-mass baseline.
    Envs {
        /// Steps per measurement.
        #[arg(long, default_value_t = 1_000_000)]
        steps: usize,
        /// Measurements per environment; the best is reported.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
    },
}

fn main() -> Result<()> {
    match Args::parse().what {
        What::Envs { steps, repeats } => bench_envs(steps, repeats),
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

fn bench_envs(steps: usize, repeats: usize) -> Result<()> {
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
        let mut env = make_maze2d(&format!(
            "maze2d-{name}-v{}",
            qtbench_envs::maze2d::MazeLayout::by_name(name)
                .expect("layout")
                .version
        ))?;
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
    Ok(())
}
