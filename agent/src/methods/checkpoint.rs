//! Checkpoints of a training run: every network, every optimiser's state and the step, written
//! atomically (a temporary directory renamed into place) so an interrupted save loses nothing.
//!
//! Each trainer says what it consists of by implementing [`Checkpoint`] in its own file (its
//! networks and optimisers by name, any state beyond them); [`save`] and [`load`] do the rest
//! for every method alike: checksums, the configuration and dimensions check, the step.

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use serde::{de::DeserializeOwned, Serialize};

/// Errors while saving or restoring a checkpoint; each names the path.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{path}: checkpoint was made with a different configuration; refusing to resume ({message})")]
    ConfigMismatch { path: PathBuf, message: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn format_err(path: &Path, e: impl ToString) -> CheckpointError {
    CheckpointError::Format {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Writes a checkpoint directory atomically: `fill` writes the files into a temporary
/// directory, which then replaces `dir` (the old one is removed only after the rename).
fn write_dir(
    dir: &Path,
    fill: impl FnOnce(&Path) -> Result<(), CheckpointError>,
) -> Result<(), CheckpointError> {
    let tmp = dir.with_extension("partial");
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    fill(&tmp)?;
    write_checksums(&tmp)?;
    let old = dir.with_extension("old");
    if dir.exists() {
        fs::rename(dir, &old).map_err(io(dir))?;
    }
    fs::rename(&tmp, dir).map_err(io(dir))?;
    if old.exists() {
        fs::remove_dir_all(&old).map_err(io(&old))?;
    }
    Ok(())
}

/// The file listing every checkpoint file's sha256.
pub const CHECKSUMS_FILE: &str = "checksums.json";

/// Lists the sha256 of every file in `dir`, so that a damaged checkpoint is an error that
/// names the file rather than a run resumed from altered weights.
fn write_checksums(dir: &Path) -> Result<(), CheckpointError> {
    let mut sums = std::collections::BTreeMap::new();
    for entry in fs::read_dir(dir).map_err(io(dir))? {
        let path = entry.map_err(io(dir))?.path();
        let bytes = fs::read(&path).map_err(io(&path))?;
        let name = path
            .file_name()
            .expect("a file")
            .to_string_lossy()
            .into_owned();
        sums.insert(name, qtbench_datasets::format::sha256_hex(&bytes));
    }
    let path = dir.join(CHECKSUMS_FILE);
    fs::write(
        &path,
        serde_json::to_vec_pretty(&sums).expect("serialisable"),
    )
    .map_err(io(&path))
}

/// Checks every file against `checksums.json` (a checkpoint from before checksums has none and
/// is taken as it is).
fn verify_checksums(dir: &Path) -> Result<(), CheckpointError> {
    let path = dir.join(CHECKSUMS_FILE);
    if !path.exists() {
        return Ok(());
    }
    let text = fs::read(&path).map_err(io(&path))?;
    let sums: std::collections::BTreeMap<String, String> =
        serde_json::from_slice(&text).map_err(|e| format_err(&path, e))?;
    for (name, expected) in &sums {
        let file = dir.join(name);
        let bytes = fs::read(&file)
            .map_err(|e| format_err(&path, format!("lists {name}, which cannot be read: {e}")))?;
        if qtbench_datasets::format::sha256_hex(&bytes) != *expected {
            return Err(format_err(
                &file,
                format!(
                    "does not match its sha256 in {CHECKSUMS_FILE}: the checkpoint is damaged \
                     (delete it, or pass --restart, to train from the start)"
                ),
            ));
        }
    }
    Ok(())
}

fn write_state(dir: &Path, state: serde_json::Value) -> Result<(), CheckpointError> {
    let state_path = dir.join("state.json");
    fs::write(
        &state_path,
        serde_json::to_vec_pretty(&state).expect("serialisable"),
    )
    .map_err(io(&state_path))
}

/// The saved state, checked against the configuration and dimensions of the resuming run;
/// returns (step, extra, the whole `state.json` for the trainer's own extra state).
fn read_state<C, E>(
    dir: &Path,
    config: &C,
    state_dim: usize,
    action_dim: usize,
) -> Result<(usize, E, serde_json::Value), CheckpointError>
where
    C: DeserializeOwned + PartialEq + std::fmt::Debug,
    E: DeserializeOwned,
{
    let state_path = dir.join("state.json");
    let text = fs::read(&state_path).map_err(io(&state_path))?;
    let state: serde_json::Value =
        serde_json::from_slice(&text).map_err(|e| format_err(&state_path, e))?;
    let saved: C =
        serde_json::from_value(state["config"].clone()).map_err(|e| format_err(&state_path, e))?;
    if saved != *config {
        return Err(CheckpointError::ConfigMismatch {
            path: dir.to_path_buf(),
            message: format!("saved {saved:?}"),
        });
    }
    if state["dims"] != serde_json::json!([state_dim, action_dim]) {
        return Err(CheckpointError::ConfigMismatch {
            path: dir.to_path_buf(),
            message: format!(
                "saved dims {}, dataset has [{state_dim}, {action_dim}]",
                state["dims"]
            ),
        });
    }
    let step = state["step"]
        .as_u64()
        .ok_or_else(|| format_err(&state_path, "missing `step`"))? as usize;
    let extra =
        serde_json::from_value(state["extra"].clone()).map_err(|e| format_err(&state_path, e))?;
    Ok((step, extra, state))
}

/// A trainer that can be saved and restored: what it consists of, named. Implemented in each
/// trainer's own file, so its fields stay private to it.
pub trait Checkpoint: Sized {
    /// The configuration a checkpoint must match to resume.
    type Config: CheckpointConfig<Trainer = Self>;

    /// A fresh trainer, the shape a checkpoint is loaded into.
    fn fresh(config: &Self::Config, state_dim: usize, action_dim: usize, device: &Device) -> Self;
    fn config(&self) -> &Self::Config;
    /// Training steps taken.
    fn step(&self) -> usize;
    /// (state dimension, action dimension).
    fn dims(&self) -> (usize, usize);
    /// Writes every network and optimiser.
    fn save_parts(&self, parts: &Parts) -> Result<(), CheckpointError>;
    /// Reads back what [`Checkpoint::save_parts`] wrote, and the step, into a fresh trainer.
    fn load_parts(self, parts: &Parts, step: usize) -> Result<Self, CheckpointError>;
    /// State beyond the networks and optimisers, as fields of `state.json` (none by default).
    fn extra_state(&self) -> serde_json::Map<String, serde_json::Value> {
        serde_json::Map::new()
    }
    /// Restores [`Checkpoint::extra_state`] from `state.json`.
    fn load_extra_state(&mut self, _state: &serde_json::Value) -> Result<(), String> {
        Ok(())
    }
}

/// The configuration of a [`Checkpoint`] trainer, so that [`load`] knows what to build from it.
pub trait CheckpointConfig:
    Serialize + DeserializeOwned + PartialEq + std::fmt::Debug + Clone
{
    type Trainer: Checkpoint<Config = Self>;
}

/// A checkpoint directory's named parts: networks and optimiser states.
pub struct Parts<'a> {
    dir: &'a Path,
}

impl Parts<'_> {
    fn file(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.bpk"))
    }

    pub fn save_module<M: Module>(&self, name: &str, module: &M) -> Result<(), CheckpointError> {
        let file = self.file(name);
        module
            .clone()
            .save_file(&file)
            .map_err(|e| format_err(&file, e))
    }

    pub fn save_optimizer(
        &self,
        name: &str,
        optimizer: &ModuleOptimizer,
    ) -> Result<(), CheckpointError> {
        let file = self.file(name);
        optimizer.save(&file).map_err(|e| format_err(&file, e))
    }

    /// `module` with the weights saved under `name`.
    pub fn load_module<M: Module>(&self, name: &str, module: M) -> Result<M, CheckpointError> {
        let file = self.file(name);
        if !file.exists() {
            return Err(format_err(&file, "missing"));
        }
        module
            .try_load_file(&file)
            .map_err(|e| format_err(&file, e))
    }

    /// The optimiser state saved under `name`, replacing `optimizer`'s.
    pub fn load_optimizer(
        &self,
        name: &str,
        optimizer: &mut ModuleOptimizer,
    ) -> Result<ModuleOptimizer, CheckpointError> {
        let file = self.file(name);
        let fresh = std::mem::replace(optimizer, burn::optim::AdamConfig::new().init());
        fresh.load(&file).map_err(|e| format_err(&file, e))
    }
}

/// Saves `trainer` and `extra` (caller state such as the log of evaluations) under `dir`.
pub fn save<T: Checkpoint, E: Serialize>(
    trainer: &T,
    extra: &E,
    dir: &Path,
) -> Result<(), CheckpointError> {
    write_dir(dir, |tmp| {
        trainer.save_parts(&Parts { dir: tmp })?;
        let mut state = serde_json::json!({
            "step": trainer.step(),
            "dims": trainer.dims(),
            "config": trainer.config(),
            "extra": extra,
        });
        let fields = state.as_object_mut().expect("an object");
        fields.extend(trainer.extra_state());
        write_state(tmp, state)
    })
}

/// Restores a trainer saved by [`save`] with the same configuration and dimensions, and the
/// caller's `extra`.
pub fn load<E: DeserializeOwned, C: CheckpointConfig>(
    config: &C,
    state_dim: usize,
    action_dim: usize,
    device: &Device,
    dir: &Path,
) -> Result<(C::Trainer, E), CheckpointError> {
    verify_checksums(dir)?;
    let (step, extra, state) = read_state(dir, config, state_dim, action_dim)?;
    let fresh = C::Trainer::fresh(config, state_dim, action_dim, device);
    let mut trainer = fresh.load_parts(&Parts { dir }, step)?;
    trainer
        .load_extra_state(&state)
        .map_err(|e| format_err(&dir.join("state.json"), e))?;
    Ok((trainer, extra))
}
