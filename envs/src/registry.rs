//! Environment ids in the D4RL style and the constructors behind them.

use crate::delayed::{DelayedReward, DELAYED_SUFFIX};
use crate::env::{Env, EnvError};
use crate::family::{EnvFamily, MAZE2D_PREFIX};
use crate::locomotion::{self, LocomotionEnv, LOCOMOTION_IDS};
use crate::maze2d::{Maze2dEnv, MazeLayout, RewardKind, LAYOUT_NAMES, STITCH_LAYOUT_NAMES};

/// What the registry knows about an id without building the environment.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    pub id: String,
    pub observation_dim: usize,
    pub action_dim: usize,
    pub max_episode_steps: usize,
}

/// Every base id (without the `-delayed` suffix), in a stable order.
pub fn base_ids() -> Vec<String> {
    let mut ids = Vec::new();
    for name in LAYOUT_NAMES {
        let layout = MazeLayout::by_name(name).expect("built-in layout");
        ids.push(format!("maze2d-{name}-v{}", layout.version));
        ids.push(format!("maze2d-{name}-dense-v{}", layout.version));
    }
    for name in STITCH_LAYOUT_NAMES {
        ids.push(format!("maze2d-{name}-stitch-v{STITCH_VERSION}"));
        ids.push(format!("maze2d-{name}-stitch-dense-v{STITCH_VERSION}"));
    }
    ids.extend(LOCOMOTION_IDS.iter().map(|id| id.to_string()));
    ids
}

/// Every registered id: each base id and its delayed-reward variant.
pub fn ids() -> Vec<String> {
    base_ids()
        .into_iter()
        .flat_map(|id| [format!("{id}{DELAYED_SUFFIX}"), id].into_iter().rev())
        .collect()
}

fn unknown(id: &str) -> EnvError {
    EnvError::UnknownId {
        id: id.to_string(),
        known: ids(),
    }
}

/// Version of the stitching-task ids (`maze2d-<layout>-stitch[-dense]-v0`): D4RL has none.
pub const STITCH_VERSION: u32 = 0;

/// Builds a maze2d environment by id: `maze2d-<layout>[-dense]-v<version>` (D4RL's), or
/// `maze2d-<layout>-stitch[-dense]-v0` (the same maze and reward, episodes starting at its
/// stitching tasks' cells).
pub fn make_maze2d(id: &str) -> Result<Maze2dEnv, EnvError> {
    let rest = id.strip_prefix(MAZE2D_PREFIX).ok_or_else(|| unknown(id))?;
    let (body, version) = rest.rsplit_once("-v").ok_or_else(|| unknown(id))?;
    let (body, reward_kind) = match body.strip_suffix("-dense") {
        Some(body) => (body, RewardKind::Dense),
        None => (body, RewardKind::Sparse),
    };
    let (name, stitch) = match body.strip_suffix("-stitch") {
        Some(name) => (name, true),
        None => (body, false),
    };
    let layout = MazeLayout::by_name(name).ok_or_else(|| unknown(id))?;
    let expected = if stitch {
        STITCH_VERSION
    } else {
        layout.version
    };
    if version != expected.to_string() || (stitch && !STITCH_LAYOUT_NAMES.contains(&name)) {
        return Err(unknown(id));
    }
    let env = Maze2dEnv::new(id, layout, reward_kind);
    Ok(if stitch { env.with_stitch_tasks() } else { env })
}

/// Builds a locomotion task by id (`hopper-like-v0`, …).
pub fn make_locomotion(id: &str) -> Result<LocomotionEnv, EnvError> {
    locomotion::task(id)
        .map(LocomotionEnv::new)
        .ok_or_else(|| unknown(id))
}

/// Builds any registered environment by id; `<id>-delayed` wraps `<id>` in [`DelayedReward`].
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    if let Some(base) = id.strip_suffix(DELAYED_SUFFIX) {
        if base.ends_with(DELAYED_SUFFIX) {
            return Err(unknown(id));
        }
        let inner = make(base).map_err(|_| unknown(id))?;
        return Ok(Box::new(DelayedReward::new(inner)));
    }
    match EnvFamily::of(id) {
        EnvFamily::Maze2d => Ok(Box::new(make_maze2d(id)?)),
        EnvFamily::Locomotion => Ok(Box::new(make_locomotion(id)?)),
    }
}

/// The spec of a registered id.
pub fn spec(id: &str) -> Result<EnvSpec, EnvError> {
    let env = make(id)?;
    Ok(EnvSpec {
        id: id.to_string(),
        observation_dim: env.observation_dim(),
        action_dim: env.action_space().dim(),
        max_episode_steps: env.max_episode_steps(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_registered_id_is_in_the_family_it_builds() {
        for id in ids() {
            let family = EnvFamily::of(&id);
            let maze = make_maze2d(id.trim_end_matches("-delayed")).is_ok();
            assert_eq!(family == EnvFamily::Maze2d, maze, "{id}");
        }
        assert_eq!(
            EnvFamily::of("hopper-like-medium-replay-v0"),
            EnvFamily::Locomotion
        );
        assert!(EnvFamily::is_maze("maze2d-large-dense-v1-delayed"));
    }

    #[test]
    fn every_listed_id_builds_and_reports_itself() {
        let ids = ids();
        // 8 D4RL mazes, 6 stitching-task mazes and 3 bodies, each also delayed.
        assert_eq!(ids.len(), 34);
        assert!(ids.contains(&"maze2d-medium-stitch-dense-v0-delayed".to_string()));
        assert!(ids.contains(&"hopper-like-v0-delayed".to_string()));
        assert!(ids.contains(&"maze2d-umaze-v1-delayed".to_string()));
        assert!(ids.contains(&"maze2d-open-v0".to_string()));
        assert!(ids.contains(&"maze2d-large-dense-v1".to_string()));
        for id in &ids {
            let env = make(id).unwrap();
            assert_eq!(env.id(), id);
        }
        assert_eq!(spec("maze2d-umaze-v1").unwrap().observation_dim, 4);
        for (id, obs, act) in [
            ("hopper-like-v0", 11, 3),
            ("halfcheetah-like-v0", 17, 6),
            ("walker2d-like-v0-delayed", 17, 6),
        ] {
            let spec = spec(id).unwrap();
            assert_eq!((spec.observation_dim, spec.action_dim), (obs, act), "{id}");
            assert_eq!(spec.max_episode_steps, 1000);
        }
        assert_eq!(spec("maze2d-medium-v1").unwrap().max_episode_steps, 600);
    }

    #[test]
    fn unknown_ids_are_errors_that_list_the_known_ones() {
        for bad in [
            "maze2d-umaze-v0",
            "maze2d-huge-v1",
            "hopper-v3",
            "hopper-like-v0-delayed-delayed",
            "maze2d-umaze",
            "",
        ] {
            let err = make(bad).unwrap_err();
            let text = err.to_string();
            assert!(text.contains(&format!("`{bad}`")), "{text}");
            assert!(text.contains("maze2d-umaze-v1") && text.contains("maze2d-open-dense-v0"));
        }
    }
}
