//! `collect`'s command line and run: the options, the progress bars, keeping an identical
//! dataset already on disk, the recording and the summary line. The collection itself is
//! [`qtbench_datasets::collect`].

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use qtbench_datasets::{
    collect, dataset_ids, default_transitions, load, save, CollectOptions, CollectProgress,
};

/// Generate a seeded, checksummed behaviour dataset (`data.npz` + `manifest.json`).
///
/// maze2d ids use D4RL's generator: a grid planner and waypoint controller driving to random
/// goal cells in one continuous run, rewards labelled against the fixed goal.
///
/// Locomotion ids (`hopper-like-medium-v0`, levels random, medium, medium-replay, expert,
/// medium-expert; bodies hopper, halfcheetah, walker2d) use linear policies trained by
/// Augmented Random Search on first use and cached under --policy-cache (minutes per body).
///
/// Any id with `-delayed` appended holds the same data with each episode's return moved onto
/// its last step. The same id, seed and arguments always give a byte-identical `data.npz`.
#[derive(Debug, Parser)]
#[command(version, long_version = crate::provenance::LONG_VERSION, about, long_about)]
pub struct Args {
    /// Dataset id, e.g. maze2d-umaze-v1 or hopper-like-medium-replay-v0-delayed (see --list).
    #[arg(required_unless_present = "list")]
    pub dataset: Option<String>,
    /// Transitions to collect [default: maze2d as D4RL: open/umaze 1M, medium 2M, large 4M;
    /// locomotion a fifth of D4RL: 200k, medium-expert 400k, medium-replay at most 200k].
    #[arg(long)]
    pub steps: Option<usize>,
    /// Seed of the behaviour run (reset, goals, waypoint jitter, action noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Standard deviation of Gaussian action noise [default: maze2d 0, as D4RL without
    /// --noisy; locomotion medium/expert/medium-expert 0.1, random and medium-replay 0].
    #[arg(long, value_name = "SIGMA", allow_negative_numbers = true)]
    pub noise: Option<f32>,
    /// Output directory [default: data/<dataset>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write a rerun recording to this .rrd file: the maze and trajectories, or the body's
    /// capsules replayed step by step.
    #[arg(long, value_name = "FILE.rrd")]
    pub record: Option<PathBuf>,
    /// Transitions written to the recording (from the start of the data).
    #[arg(long, default_value_t = 20_000)]
    pub record_steps: usize,
    /// Where trained behaviour policies (ARS runs and reference scores) are cached.
    #[arg(long, default_value = qtbench_datasets::locomotion::collect::DEFAULT_POLICY_CACHE)]
    pub policy_cache: PathBuf,
    /// ARS iterations for a locomotion behaviour policy [default: hopper 200, walker2d 300,
    /// halfcheetah 300].
    #[arg(long)]
    pub ars_iterations: Option<usize>,
    /// Worker threads for behaviour-policy training [default: all cores]; results do not
    /// depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Regenerate even if an identical dataset already exists in the output directory.
    #[arg(long)]
    pub force: bool,
    /// List the known ids and exit.
    #[arg(long)]
    pub list: bool,
}

/// Collects what `args` asks for and prints its summary line.
pub fn run(args: &Args) -> Result<()> {
    if args.list {
        for id in dataset_ids() {
            println!("{id}");
        }
        return Ok(());
    }
    let id = args.dataset.clone().expect("clap enforces the id");
    if let Some(noise) = args.noise {
        if !(noise.is_finite() && noise >= 0.0) {
            bail!("--noise must be a finite, non-negative standard deviation, got {noise}");
        }
    }
    if args.ars_iterations == Some(0) {
        bail!("--ars-iterations must be at least 1");
    }
    let total = match args.steps {
        Some(0) => bail!("--steps must be at least 1"),
        Some(n) => n,
        None => default_transitions(&id)?,
    };
    let options = CollectOptions {
        transitions: Some(total),
        seed: args.seed,
        action_noise: args.noise,
        policy_cache: Some(args.policy_cache.clone()),
        threads: args.threads,
        ars_iterations: args.ars_iterations,
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("data").join(&id));
    let started = Instant::now();

    // One bar at a time: ARS iterations (locomotion, first use only), then transitions.
    let bar_style = |template: &str| {
        ProgressStyle::with_template(template)
            .expect("valid template")
            .progress_chars("=> ")
    };
    let mut training: Option<ProgressBar> = None;
    let mut collecting: Option<ProgressBar> = None;
    let (manifest, data) = collect(&id, &options, &mut |p| match p {
        CollectProgress::Training {
            iteration,
            iterations,
            eval_return,
            rollout_return,
        } => {
            let bar = training.get_or_insert_with(|| {
                ProgressBar::new(iterations as u64).with_style(bar_style(
                    "{msg} [{bar:30}] iteration {pos}/{len} eta {eta}",
                ))
            });
            bar.set_position(iteration as u64);
            bar.set_message(format!(
                "ARS behaviour policy: eval return {eval_return:.1}, rollouts {rollout_return:.1}"
            ));
        }
        CollectProgress::Collecting { done, total } => {
            if let Some(bar) = training.take() {
                bar.finish_and_clear();
            }
            let bar = collecting.get_or_insert_with(|| {
                let bar = ProgressBar::new(total as u64).with_style(bar_style(
                    "{msg} [{bar:40}] {human_pos}/{human_len} {per_sec} eta {eta}",
                ));
                bar.set_message(format!("collect {id}"));
                bar
            });
            bar.set_position(done as u64)
        }
    })?;
    for bar in training.into_iter().chain(collecting) {
        bar.finish_and_clear();
    }

    let existing = load(&out)
        .ok()
        .filter(|d| d.manifest.generator == manifest.generator && d.manifest.seed == manifest.seed);
    let dataset = match existing {
        Some(d) if !args.force && d.transitions == data => {
            eprintln!("{}: identical dataset already present, kept", out.display());
            d
        }
        _ => save(&out, manifest, &data).with_context(|| format!("writing {}", out.display()))?,
    };

    if let Some(path) = &args.record {
        record(path, &id, &dataset.transitions, args.record_steps)?;
    }
    let m = &dataset.manifest;
    let segments = if m.goal_segments != m.episodes {
        format!(" ({} goal segments)", m.goal_segments)
    } else {
        String::new()
    };
    println!(
        "{id}: {} transitions, {} episodes{segments}, reference random {:.3} expert {:.3}, sha256 {}, {:.1}s -> {}",
        m.transitions,
        m.episodes,
        m.reference_scores.random,
        m.reference_scores.expert,
        m.sha256,
        started.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

#[cfg(feature = "rerun")]
fn record(
    path: &std::path::Path,
    id: &str,
    data: &qtbench_datasets::Transitions,
    steps: usize,
) -> Result<()> {
    let env_id = id
        .strip_suffix(qtbench_datasets::DELAYED_SUFFIX)
        .unwrap_or(id);
    let written = match qtbench_envs::make_maze2d(env_id) {
        Ok(env) => qtbench_datasets::record::record_maze2d(path, env.layout(), data, steps),
        Err(_) => {
            let manifest_env = qtbench_datasets::locomotion::LocomotionDatasetId::parse(id)
                .map(|d| d.base_env_id)
                .ok_or_else(|| anyhow::anyhow!("no recording for `{id}`"))?;
            qtbench_datasets::record::record_locomotion(path, &manifest_env, data, steps)
        }
    };
    written.map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
    eprintln!("recording written to {}", path.display());
    Ok(())
}

#[cfg(not(feature = "rerun"))]
fn record(
    _path: &std::path::Path,
    _id: &str,
    _data: &qtbench_datasets::Transitions,
    _steps: usize,
) -> Result<()> {
    bail!("this build has no rerun support; rebuild with the default `rerun` feature")
}
