//! `bench`'s command line and what each subcommand measures.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};
use qtbench_agent::precision::{set_matmul_precision, MatmulPrecision};
use qtbench_agent::DeviceChoice;

use super::anchors::Anchors;
use super::kernels::{bench_kernels, KernelShapes};
use super::measure::{bench_envs, bench_eval, bench_train, train_one, Baselines};

/// Measure qtbench's throughput on this machine.
///
/// With `--anchors PYTHON` each measurement is interleaved with the reference implementation's
/// (experiments/anchors/: the official QT step, CORL's CQL step, Gymnasium / MuJoCo loops), twice,
/// and only those same-run ratios are printed; without it the figures are absolute.
#[derive(Debug, Parser)]
#[command(version, long_version = crate::provenance::LONG_VERSION, about, long_about)]
pub struct Args {
    /// A Python with the anchors' packages (see experiments/anchors/setup.sh).
    #[arg(long, global = true, value_name = "PYTHON")]
    pub anchors: Option<PathBuf>,
    /// Where setup.sh put the QT and CORL checkouts.
    #[arg(long, global = true, default_value = "~/.cache/qtbench-anchors")]
    pub anchor_root: String,
    /// The anchor harnesses (default: this checkout's experiments/anchors, as built); for a
    /// binary run away from its checkout, e.g. on a GPU machine.
    #[arg(long, global = true, value_name = "DIR")]
    pub anchor_scripts: Option<PathBuf>,
    /// Where PyTorch runs the training anchors (default: bench's device for cpu and cuda[:N]);
    /// needed for a Vulkan or WebGPU adapter, which PyTorch cannot drive: e.g. cuda:0 for the
    /// same GPU through CUDA.
    #[arg(long, global = true, value_name = "TORCH_DEVICE")]
    pub anchor_device: Option<String>,
    /// Where `train` and `eval` compute: cpu (burn-flex), ndarray, cuda[:N], vulkan[:N],
    /// vulkan:cpu, wgpu[:N] or wgpu:cpu; all but cpu need qtbench built with the cargo feature of that name.
    #[arg(long, global = true, default_value = "cpu")]
    pub device: DeviceChoice,
    #[command(subcommand)]
    pub what: What,
}

#[derive(Debug, Subcommand)]
pub enum What {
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
    /// batch 64, 1 head, critic width d, per full CQL step (`cql`: critics + penalty,
    /// actor, α, targets; CORL's batch 256 and 3×256 networks, state 17, action 6), and per
    /// TD3+BC and IQL step (`td3bc`, `iql`: CORL's 2×256 networks and batch 256, same
    /// dimensions), on 1 and 2 threads.
    Train {
        /// Timed steps per measurement (after 3 warm-up steps).
        #[arg(long, default_value_t = 20)]
        steps: usize,
        /// Thread counts to measure (each in a child process with RAYON_NUM_THREADS set).
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Configs to measure: a, b (QT benchmark configs), paper (the paper preset: d 256,
        /// 4 layers, 4 heads, K 20, batch 256; seconds per step on a CPU), cql, td3bc, iql.
        #[arg(long, value_delimiter = ',', default_value = "a,b,cql,td3bc,iql")]
        configs: Vec<String>,
        /// Leave glibc's allocator thresholds at their defaults (the baseline of
        /// `keep_freed_tensor_memory`, which `train` applies).
        #[arg(long)]
        malloc_defaults: bool,
        /// Call the tensor kernels from the main thread, outside rayon's pool (the baseline of
        /// `on_tensor_threads`, which `train` applies).
        #[arg(long)]
        outside_pool: bool,
        /// Measure each step twice in every round, with burn's tensor ops in place of the fused
        /// host kernels (Mish, layer norm, linear, attention weights) and then with them, and
        /// print their ratio.
        #[arg(long)]
        compare_kernels: bool,
        /// Precisions of the linear layers' products to measure, each in every round after the
        /// one before it (f32, bf16: operands rounded to bf16, f32 sums, on AVX512-BF16); with
        /// --anchors the reference step runs at the same precision (bf16: PyTorch's bf16
        /// autocast).
        #[arg(long, value_delimiter = ',', default_value = "f32")]
        precision: Vec<MatmulPrecision>,
    },
    /// Cost of one evaluation (all episodes × all candidate RTGs stepped together, one batched
    /// policy and critic pass per env step) beside the same episodes evaluated one at a time,
    /// with the small preset's network (untrained) on maze2d-umaze.
    Eval {
        /// Episodes per evaluation.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
    },
    /// Milliseconds per call of each fused host kernel beside the burn ops it replaces, on the
    /// same activations in this process, alternating, two rounds (the critics' Mish: its value
    /// and slope for a trained critic, its value alone for targets and inference; the policy's
    /// layer norm, its MLP's first linear layer and its attention weights, with and without
    /// their backward passes; where the CPU has AVX512-BF16, that linear layer with bf16
    /// products against f32 ones).
    Kernels {
        /// Timed calls per measurement (after two warm-up calls).
        #[arg(long, default_value_t = 200)]
        calls: usize,
        /// Rows of the activations (the quick bodies' critic sees 640: batch 64 × K 10).
        #[arg(long, default_value_t = 640)]
        rows: usize,
        /// Columns of the activations (the quick bodies' critic width).
        #[arg(long, default_value_t = 256)]
        cols: usize,
        /// Rows of the policy's activations (the small preset's: batch 64 × K 10 × 3 tokens).
        #[arg(long, default_value_t = 1920)]
        policy_rows: usize,
        /// Width of the policy (the small preset's d).
        #[arg(long, default_value_t = 64)]
        policy_width: usize,
        /// Tokens per sequence of the policy's attention (K 10 × 3); the policy rows hold
        /// policy-rows / tokens sequences.
        #[arg(long, default_value_t = 30)]
        tokens: usize,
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
        #[arg(long)]
        reference_kernels: bool,
        #[arg(long, default_value = "f32")]
        precision: MatmulPrecision,
    },
}

/// Runs the benchmark `args` asks for.
pub fn run(args: Args) -> Result<()> {
    let open = |choice: DeviceChoice| choice.device().map_err(|e| anyhow::anyhow!(e));
    let anchors = Anchors::new(
        args.anchors,
        &args.anchor_root,
        args.anchor_scripts,
        args.device,
        args.anchor_device,
    )?;
    match args.what {
        What::Envs {
            steps,
            repeats,
            only,
        } => bench_envs(
            steps,
            repeats,
            only.as_deref().unwrap_or(""),
            anchors.as_ref(),
        ),
        What::Train {
            steps,
            threads,
            configs,
            malloc_defaults,
            outside_pool,
            compare_kernels,
            precision,
        } => {
            open(args.device)?;
            // The check each child makes, here before any measurement.
            for p in &precision {
                p.supported_on(args.device)
                    .map_err(|e| anyhow::anyhow!(e))?;
            }
            let baselines = Baselines {
                malloc_defaults,
                outside_pool,
                compare_kernels,
                precisions: precision,
            };
            bench_train(
                steps,
                &threads,
                &configs,
                &baselines,
                args.device,
                anchors.as_ref(),
            )
        }
        What::Kernels {
            calls,
            rows,
            cols,
            policy_rows,
            policy_width,
            tokens,
        } => {
            let shapes = KernelShapes {
                rows,
                cols,
                policy_rows,
                policy_width,
                tokens,
            };
            qtbench_agent::on_tensor_threads(|| bench_kernels(calls, &shapes))
        }
        What::Eval { episodes } => {
            let device = open(args.device)?;
            qtbench_agent::on_tensor_threads(|| bench_eval(episodes, &device))
        }
        What::TrainOne {
            config,
            steps,
            malloc_defaults,
            outside_pool,
            reference_kernels,
            precision,
        } => {
            qtbench_agent::fused::set_fused_kernels(!reference_kernels);
            set_matmul_precision(precision).map_err(|e| anyhow::anyhow!(e))?;
            if !malloc_defaults {
                qtbench_agent::keep_freed_tensor_memory();
            }
            let device = open(args.device)?;
            if outside_pool {
                qtbench_agent::outside_tensor_threads(|| train_one(&config, steps, &device))
            } else {
                qtbench_agent::on_tensor_threads(|| train_one(&config, steps, &device))
            }
        }
    }
}
