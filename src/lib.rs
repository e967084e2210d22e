//! The qtbench suite's own library: what its binaries share beyond the envs, datasets and
//! agent crates (today, `ablate`'s tables, presets, run plan and report).

pub mod ablate;
