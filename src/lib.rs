//! The qtbench suite's own library: what its binaries share beyond the envs, datasets and
//! agent crates: `train`'s run, `bench`'s measurements (the loop every method shares), `ablate`'s tables, presets, run
//! plan and report, and `--set` overrides. The binaries parse arguments and print.

pub mod ablate;
pub mod bench;
pub mod overrides;
pub mod train;
