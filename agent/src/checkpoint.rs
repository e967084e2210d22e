//! Checkpoints of a training run: every network, both optimisers' state and the step, written
//! atomically (a temporary directory renamed into place) so an interrupted save loses nothing.

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use serde::{de::DeserializeOwned, Serialize};

use crate::cql::{CqlConfig, CqlTrainer};
use crate::iql::{IqlConfig, IqlTrainer};
use crate::qt::{QtConfig, QtTrainer};
use crate::td3_bc::{Td3BcConfig, Td3BcTrainer};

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

fn save_optimizer(
    optimizer: &ModuleOptimizer,
    dir: &Path,
    name: &str,
) -> Result<(), CheckpointError> {
    let file = bpk(dir, name);
    optimizer.save(&file).map_err(|e| format_err(&file, e))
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
/// returns (step, extra).
fn read_state<C, E>(
    dir: &Path,
    config: &C,
    state_dim: usize,
    action_dim: usize,
) -> Result<(usize, E), CheckpointError>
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
    Ok((step, extra))
}

/// Saves the trainer and `extra` (caller state such as the log of evaluations) under `dir`.
pub fn save<E: Serialize>(
    trainer: &QtTrainer,
    extra: &E,
    dir: &Path,
) -> Result<(), CheckpointError> {
    write_dir(dir, |tmp| {
        save_module(&trainer.policy, tmp, "policy")?;
        save_module(&trainer.ema_policy, tmp, "ema_policy")?;
        save_module(&trainer.critic, tmp, "critic")?;
        save_module(&trainer.critic_target, tmp, "critic_target")?;
        save_optimizer(&trainer.actor_optim, tmp, "actor_optim")?;
        save_optimizer(&trainer.critic_optim, tmp, "critic_optim")?;
        write_state(
            tmp,
            serde_json::json!({
                "step": trainer.step,
                "dims": trainer.dims(),
                "config": trainer.config,
                "extra": extra,
            }),
        )
    })
}

/// Restores a trainer saved by [`save`] with the same configuration and dimensions.
pub fn load<E: DeserializeOwned>(
    config: &QtConfig,
    state_dim: usize,
    action_dim: usize,
    device: &Device,
    dir: &Path,
) -> Result<(QtTrainer, E), CheckpointError> {
    verify_checksums(dir)?;
    let (step, extra) = read_state(dir, config, state_dim, action_dim)?;
    let mut trainer = QtTrainer::new(config.clone(), state_dim, action_dim, device);
    trainer.policy = load_module(trainer.policy, dir, "policy")?;
    trainer.ema_policy = load_module(trainer.ema_policy, dir, "ema_policy")?;
    trainer.critic = load_module(trainer.critic, dir, "critic")?;
    trainer.critic_target = load_module(trainer.critic_target, dir, "critic_target")?;
    trainer.actor_optim = load_optimizer(&mut trainer.actor_optim, dir, "actor_optim")?;
    trainer.critic_optim = load_optimizer(&mut trainer.critic_optim, dir, "critic_optim")?;
    trainer.step = step;
    Ok((trainer, extra))
}

/// Saves a CQL trainer (actor, critics, targets, both temperatures, four optimisers) and
/// `extra` under `dir`.
pub fn save_cql<E: Serialize>(
    trainer: &CqlTrainer,
    extra: &E,
    dir: &Path,
) -> Result<(), CheckpointError> {
    write_dir(dir, |tmp| {
        save_module(&trainer.actor, tmp, "actor")?;
        save_module(&trainer.critic, tmp, "critic")?;
        save_module(&trainer.critic_target, tmp, "critic_target")?;
        save_module(&trainer.log_alpha, tmp, "log_alpha")?;
        save_module(&trainer.log_alpha_prime, tmp, "log_alpha_prime")?;
        save_optimizer(&trainer.actor_optim, tmp, "actor_optim")?;
        save_optimizer(&trainer.critic_optim, tmp, "critic_optim")?;
        save_optimizer(&trainer.alpha_optim, tmp, "alpha_optim")?;
        save_optimizer(&trainer.alpha_prime_optim, tmp, "alpha_prime_optim")?;
        write_state(
            tmp,
            serde_json::json!({
                "step": trainer.step,
                "dims": trainer.dims(),
                "config": trainer.config,
                "extra": extra,
            }),
        )
    })
}

/// Restores a CQL trainer saved by [`save_cql`] with the same configuration and dimensions.
pub fn load_cql<E: DeserializeOwned>(
    config: &CqlConfig,
    state_dim: usize,
    action_dim: usize,
    device: &Device,
    dir: &Path,
) -> Result<(CqlTrainer, E), CheckpointError> {
    verify_checksums(dir)?;
    let (step, extra) = read_state(dir, config, state_dim, action_dim)?;
    let mut t = CqlTrainer::new(config.clone(), state_dim, action_dim, device);
    t.actor = load_module(t.actor, dir, "actor")?;
    t.critic = load_module(t.critic, dir, "critic")?;
    t.critic_target = load_module(t.critic_target, dir, "critic_target")?;
    t.log_alpha = load_module(t.log_alpha, dir, "log_alpha")?;
    t.log_alpha_prime = load_module(t.log_alpha_prime, dir, "log_alpha_prime")?;
    t.actor_optim = load_optimizer(&mut t.actor_optim, dir, "actor_optim")?;
    t.critic_optim = load_optimizer(&mut t.critic_optim, dir, "critic_optim")?;
    t.alpha_optim = load_optimizer(&mut t.alpha_optim, dir, "alpha_optim")?;
    t.alpha_prime_optim = load_optimizer(&mut t.alpha_prime_optim, dir, "alpha_prime_optim")?;
    t.step = step;
    Ok((t, extra))
}

/// Saves a TD3+BC trainer: the networks, their targets and optimisers, the step.
pub fn save_td3bc<E: Serialize>(
    trainer: &Td3BcTrainer,
    extra: &E,
    dir: &Path,
) -> Result<(), CheckpointError> {
    write_dir(dir, |tmp| {
        save_module(&trainer.actor, tmp, "actor")?;
        save_module(&trainer.actor_target, tmp, "actor_target")?;
        save_module(&trainer.critic, tmp, "critic")?;
        save_module(&trainer.critic_target, tmp, "critic_target")?;
        save_optimizer(&trainer.actor_optim, tmp, "actor_optim")?;
        save_optimizer(&trainer.critic_optim, tmp, "critic_optim")?;
        write_state(
            tmp,
            serde_json::json!({
                "step": trainer.step,
                "dims": trainer.dims(),
                "config": trainer.config,
                "last_actor": trainer.last_actor(),
                "extra": extra,
            }),
        )
    })
}

/// Restores a TD3+BC trainer saved by [`save_td3bc`] with the same configuration and
/// dimensions.
pub fn load_td3bc<E: DeserializeOwned>(
    config: &Td3BcConfig,
    state_dim: usize,
    action_dim: usize,
    device: &Device,
    dir: &Path,
) -> Result<(Td3BcTrainer, E), CheckpointError> {
    verify_checksums(dir)?;
    let (step, extra) = read_state(dir, config, state_dim, action_dim)?;
    let state_path = dir.join("state.json");
    let state: serde_json::Value =
        serde_json::from_slice(&fs::read(&state_path).map_err(io(&state_path))?)
            .map_err(|e| format_err(&state_path, e))?;
    let last_actor = serde_json::from_value(state["last_actor"].clone())
        .map_err(|e| format_err(&state_path, e))?;
    let mut t = Td3BcTrainer::new(config.clone(), state_dim, action_dim, device);
    t.actor = load_module(t.actor, dir, "actor")?;
    t.actor_target = load_module(t.actor_target, dir, "actor_target")?;
    t.critic = load_module(t.critic, dir, "critic")?;
    t.critic_target = load_module(t.critic_target, dir, "critic_target")?;
    t.actor_optim = load_optimizer(&mut t.actor_optim, dir, "actor_optim")?;
    t.critic_optim = load_optimizer(&mut t.critic_optim, dir, "critic_optim")?;
    t.step = step;
    t.set_last_actor(last_actor);
    Ok((t, extra))
}

/// Saves an IQL trainer: the actor, V, the critics and their targets, the optimisers, the step.
pub fn save_iql<E: Serialize>(
    trainer: &IqlTrainer,
    extra: &E,
    dir: &Path,
) -> Result<(), CheckpointError> {
    write_dir(dir, |tmp| {
        save_module(&trainer.actor, tmp, "actor")?;
        save_module(&trainer.value, tmp, "value")?;
        save_module(&trainer.critic, tmp, "critic")?;
        save_module(&trainer.critic_target, tmp, "critic_target")?;
        save_optimizer(&trainer.actor_optim, tmp, "actor_optim")?;
        save_optimizer(&trainer.value_optim, tmp, "value_optim")?;
        save_optimizer(&trainer.critic_optim, tmp, "critic_optim")?;
        write_state(
            tmp,
            serde_json::json!({
                "step": trainer.step,
                "dims": trainer.dims(),
                "config": trainer.config,
                "extra": extra,
            }),
        )
    })
}

/// Restores an IQL trainer saved by [`save_iql`] with the same configuration and dimensions.
pub fn load_iql<E: DeserializeOwned>(
    config: &IqlConfig,
    state_dim: usize,
    action_dim: usize,
    device: &Device,
    dir: &Path,
) -> Result<(IqlTrainer, E), CheckpointError> {
    verify_checksums(dir)?;
    let (step, extra) = read_state(dir, config, state_dim, action_dim)?;
    let mut t = IqlTrainer::new(config.clone(), state_dim, action_dim, device);
    t.actor = load_module(t.actor, dir, "actor")?;
    t.value = load_module(t.value, dir, "value")?;
    t.critic = load_module(t.critic, dir, "critic")?;
    t.critic_target = load_module(t.critic_target, dir, "critic_target")?;
    t.actor_optim = load_optimizer(&mut t.actor_optim, dir, "actor_optim")?;
    t.value_optim = load_optimizer(&mut t.value_optim, dir, "value_optim")?;
    t.critic_optim = load_optimizer(&mut t.critic_optim, dir, "critic_optim")?;
    t.step = step;
    Ok((t, extra))
}
