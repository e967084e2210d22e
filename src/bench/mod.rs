//! `bench`: throughput benchmarks, each beside a baseline measured in the same run: the
//! command line ([`Args`], [`run`]), the reference harnesses' driver (`anchors`) and the
//! measurements (`measure`).

mod anchors;
mod cli;
mod fma_peak;
mod kernels;
mod measure;

pub use cli::{run, Args};
