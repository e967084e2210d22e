//! `bench`: throughput benchmarks, each beside a baseline measured in the same run (the
//! measurements themselves are `qtbench::bench`).

use anyhow::Result;
use clap::Parser;
use qtbench::bench::{run, Args};

fn main() -> Result<()> {
    run(Args::parse())
}
