//! `collect`: generate a behaviour dataset for an environment id.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use qtbench_datasets::{collect, default_transitions, load, save, CollectOptions};

/// Generate a seeded, checksummed behaviour dataset (`data.npz` + `manifest.json`).
///
/// maze2d ids use D4RL's generator: a grid planner and waypoint controller driving to random
/// goal cells in one continuous run, rewards labelled against the fixed goal. The same id, seed
/// and arguments always give a byte-identical `data.npz`.
#[derive(Debug, Parser)]
#[command(version, about, long_about)]
struct Args {
    /// Dataset / environment id, e.g. maze2d-umaze-v1 (see --list).
    #[arg(required_unless_present = "list")]
    dataset: Option<String>,
    /// Transitions to collect [default: D4RL's size: open/umaze 1M, medium 2M, large 4M].
    #[arg(long)]
    steps: Option<usize>,
    /// Seed of the behaviour run (reset, goals, waypoint jitter, action noise).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Standard deviation of Gaussian action noise [default: 0, as D4RL without --noisy].
    #[arg(long, value_name = "SIGMA", allow_negative_numbers = true)]
    noise: Option<f32>,
    /// Output directory [default: data/<dataset>].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write a rerun recording of the maze and the trajectories to this .rrd file.
    #[arg(long, value_name = "FILE.rrd")]
    record: Option<PathBuf>,
    /// Transitions written to the recording (from the start of the data).
    #[arg(long, default_value_t = 20_000)]
    record_steps: usize,
    /// Regenerate even if an identical dataset already exists in the output directory.
    #[arg(long)]
    force: bool,
    /// List the known ids and exit.
    #[arg(long)]
    list: bool,
}

fn main() -> Result<()> {
    let args = Args::parse();
    if args.list {
        for id in qtbench_envs::ids() {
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
    let total = match args.steps {
        Some(0) => bail!("--steps must be at least 1"),
        Some(n) => n,
        None => default_transitions(&id)?,
    };
    let options = CollectOptions {
        transitions: Some(total),
        seed: args.seed,
        action_noise: args.noise,
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("data").join(&id));
    let started = Instant::now();

    let bar = ProgressBar::new(total as u64).with_style(
        ProgressStyle::with_template(
            "{msg} [{bar:40}] {human_pos}/{human_len} {per_sec} eta {eta}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_message(format!("collect {id}"));
    let (manifest, data) = collect(&id, &options, &mut |done| bar.set_position(done as u64))?;
    bar.finish_and_clear();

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
    println!(
        "{id}: {} transitions, {} episodes ({} goal segments), reference random {:.3} expert {:.3}, sha256 {}, {:.1}s -> {}",
        m.transitions,
        m.episodes,
        m.goal_segments,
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
    let env = qtbench_envs::make_maze2d(id)?;
    qtbench_datasets::record::record_maze2d(path, env.layout(), data, steps)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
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
