//! Checkpoints of a training run: every network, both optimisers' state and the step, written
//! atomically (a temporary directory renamed into place) so an interrupted save loses nothing.

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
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

const MODULES: [&str; 4] = ["policy", "ema_policy", "critic", "critic_target"];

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
    let file = |name: &str| tmp.join(format!("{name}.bpk"));
    trainer
        .policy
        .clone()
        .save_file(file("policy"))
        .map_err(|e| format_err(&tmp, e))?;
    trainer
        .ema_policy
        .clone()
        .save_file(file("ema_policy"))
        .map_err(|e| format_err(&tmp, e))?;
    trainer
        .critic
        .clone()
        .save_file(file("critic"))
        .map_err(|e| format_err(&tmp, e))?;
    trainer
        .critic_target
        .clone()
        .save_file(file("critic_target"))
        .map_err(|e| format_err(&tmp, e))?;
    trainer
        .actor_optim
        .save(file("actor_optim"))
        .map_err(|e| format_err(&tmp, e))?;
    trainer
        .critic_optim
        .save(file("critic_optim"))
        .map_err(|e| format_err(&tmp, e))?;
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
    let file = |name: &str| dir.join(format!("{name}.bpk"));
    for name in MODULES {
        if !file(name).exists() {
            return Err(format_err(&file(name), "missing"));
        }
    }
    trainer.policy = trainer
        .policy
        .try_load_file(file("policy"))
        .map_err(|e| format_err(&file("policy"), e))?;
    trainer.ema_policy = trainer
        .ema_policy
        .try_load_file(file("ema_policy"))
        .map_err(|e| format_err(&file("ema_policy"), e))?;
    trainer.critic = trainer
        .critic
        .try_load_file(file("critic"))
        .map_err(|e| format_err(&file("critic"), e))?;
    trainer.critic_target = trainer
        .critic_target
        .try_load_file(file("critic_target"))
        .map_err(|e| format_err(&file("critic_target"), e))?;
    let actor_optim = std::mem::replace(
        &mut trainer.actor_optim,
        burn::optim::AdamConfig::new().init(),
    );
    trainer.actor_optim = actor_optim
        .load(file("actor_optim"))
        .map_err(|e| format_err(&file("actor_optim"), e))?;
    let critic_optim = std::mem::replace(
        &mut trainer.critic_optim,
        burn::optim::AdamConfig::new().init(),
    );
    trainer.critic_optim = critic_optim
        .load(file("critic_optim"))
        .map_err(|e| format_err(&file("critic_optim"), e))?;
    trainer.step = state["step"]
        .as_u64()
        .ok_or_else(|| format_err(&state_path, "missing `step`"))? as usize;
    let extra =
        serde_json::from_value(state["extra"].clone()).map_err(|e| format_err(&state_path, e))?;
    Ok((trainer, extra))
}
