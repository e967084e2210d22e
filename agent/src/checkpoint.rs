//! Checkpoints of a training run: every network, both optimisers' state and the step, written
//! atomically (a temporary directory renamed into place) so an interrupted save loses nothing.

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use serde::{de::DeserializeOwned, Serialize};

use crate::qt::{QtConfig, QtTrainer};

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

fn bpk(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.bpk"))
}

fn save_module<M: Module>(module: &M, dir: &Path, name: &str) -> Result<(), CheckpointError> {
    let file = bpk(dir, name);
    module
        .clone()
        .save_file(&file)
        .map_err(|e| format_err(&file, e))
}

fn load_module<M: Module>(module: M, dir: &Path, name: &str) -> Result<M, CheckpointError> {
    let file = bpk(dir, name);
    if !file.exists() {
        return Err(format_err(&file, "missing"));
    }
    module
        .try_load_file(&file)
        .map_err(|e| format_err(&file, e))
}

fn load_optimizer(
    optimizer: &mut ModuleOptimizer,
    dir: &Path,
    name: &str,
) -> Result<ModuleOptimizer, CheckpointError> {
    let file = bpk(dir, name);
    let fresh = std::mem::replace(optimizer, burn::optim::AdamConfig::new().init());
    fresh.load(&file).map_err(|e| format_err(&file, e))
}

/// Saves the trainer and `extra` (caller state such as the log of evaluations) under `dir`.
pub fn save<E: Serialize>(
    trainer: &QtTrainer,
    extra: &E,
    dir: &Path,
) -> Result<(), CheckpointError> {
    let tmp = dir.with_extension("partial");
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    save_module(&trainer.policy, &tmp, "policy")?;
    save_module(&trainer.ema_policy, &tmp, "ema_policy")?;
    save_module(&trainer.critic, &tmp, "critic")?;
    save_module(&trainer.critic_target, &tmp, "critic_target")?;
    let file = bpk(&tmp, "actor_optim");
    trainer
        .actor_optim
        .save(&file)
        .map_err(|e| format_err(&file, e))?;
    let file = bpk(&tmp, "critic_optim");
    trainer
        .critic_optim
        .save(&file)
        .map_err(|e| format_err(&file, e))?;
    let state = serde_json::json!({
        "step": trainer.step,
        "dims": trainer.dims(),
        "config": trainer.config,
        "extra": extra,
    });
    let state_path = tmp.join("state.json");
    fs::write(
        &state_path,
        serde_json::to_vec_pretty(&state).expect("serialisable"),
    )
    .map_err(io(&state_path))?;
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

/// Restores a trainer saved by [`save`] with the same configuration and dimensions.
pub fn load<E: DeserializeOwned>(
    config: &QtConfig,
    state_dim: usize,
    action_dim: usize,
    device: &Device,
    dir: &Path,
) -> Result<(QtTrainer, E), CheckpointError> {
    let state_path = dir.join("state.json");
    let text = fs::read(&state_path).map_err(io(&state_path))?;
    let state: serde_json::Value =
        serde_json::from_slice(&text).map_err(|e| format_err(&state_path, e))?;
    let saved: QtConfig =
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
    let mut trainer = QtTrainer::new(config.clone(), state_dim, action_dim, device);
    trainer.policy = load_module(trainer.policy, dir, "policy")?;
    trainer.ema_policy = load_module(trainer.ema_policy, dir, "ema_policy")?;
    trainer.critic = load_module(trainer.critic, dir, "critic")?;
    trainer.critic_target = load_module(trainer.critic_target, dir, "critic_target")?;
    trainer.actor_optim = load_optimizer(&mut trainer.actor_optim, dir, "actor_optim")?;
    trainer.critic_optim = load_optimizer(&mut trainer.critic_optim, dir, "critic_optim")?;
    trainer.step = state["step"]
        .as_u64()
        .ok_or_else(|| format_err(&state_path, "missing `step`"))? as usize;
    let extra =
        serde_json::from_value(state["extra"].clone()).map_err(|e| format_err(&state_path, e))?;
    Ok((trainer, extra))
}
