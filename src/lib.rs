//! The qtbench suite's own library: what its binaries share beyond the envs, datasets and
//! agent crates: `ablate`'s tables, presets, run plan and report, and `--set` overrides.

pub mod ablate;
pub mod overrides;
