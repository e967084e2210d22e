//! `ablate`: the paper's ablation tables in one command — datasets collected on demand, each
//! (cell, seed) trained and evaluated by `train`, results written atomically per run, a
//! report in Markdown, CSV and SVG (the run itself is `qtbench::ablate::cli`).

use anyhow::Result;
use clap::Parser;
use qtbench::ablate::cli::{run, Args};

fn main() -> Result<()> {
    run(&Args::parse())
}
