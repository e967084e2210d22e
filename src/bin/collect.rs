//! `collect`: generate a behaviour dataset for an environment id (the run itself is
//! `qtbench::collect`).

use anyhow::Result;
use clap::Parser;
use qtbench::collect::{run, Args};

fn main() -> Result<()> {
    run(&Args::parse())
}
