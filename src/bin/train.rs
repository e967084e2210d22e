//! `train`: train QT, DT, BC, CQL or QDT on a dataset and evaluate it (the run itself is
//! `qtbench::train`).

use anyhow::Result;
use clap::Parser;
use qtbench::train::{run, Args};

fn main() -> Result<()> {
    let args = Args::parse();
    qtbench_agent::keep_freed_tensor_memory();
    qtbench_agent::on_tensor_threads(|| run(args))
}
