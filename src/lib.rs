//! The qtbench suite's own library: what its binaries share beyond the envs, datasets and
//! agent crates. `collect`'s run, `train`'s run (the loop every method shares), `bench`'s
//! measurements, `ablate`'s tables, presets, run plan and report, `--set` overrides and which
//! code a build is (`provenance`). The binaries only parse arguments and call these.
pub mod ablate;
pub mod bench;
pub mod collect;
pub mod overrides;
pub mod provenance;
pub mod train;
