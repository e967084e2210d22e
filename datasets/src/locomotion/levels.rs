//! D4RL-style locomotion dataset ids: `<body>-like-<level>-v0`, optionally `-delayed`.

use serde::{Deserialize, Serialize};

/// Behaviour levels, as D4RL names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Level {
    /// Uniformly random actions.
    Random,
    /// The first ARS checkpoint at ≥ 40 % of the way from the zero policy's return to the
    /// final one, with action noise.
    Medium,
    /// Every training rollout ARS made until the medium checkpoint (thinned to the size cap).
    MediumReplay,
    /// The final ARS policy, with action noise.
    Expert,
    /// Medium and expert data concatenated, half each.
    MediumExpert,
}

impl Level {
    pub const ALL: [Level; 5] = [
        Level::Random,
        Level::Medium,
        Level::MediumReplay,
        Level::Expert,
        Level::MediumExpert,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Level::Random => "random",
            Level::Medium => "medium",
            Level::MediumReplay => "medium-replay",
            Level::Expert => "expert",
            Level::MediumExpert => "medium-expert",
        }
    }

    /// Transitions by default: a fifth of D4RL's 1M (2M for medium-expert); medium-replay
    /// is capped at the same 200k (D4RL's are 200k–400k).
    pub fn default_transitions(self) -> usize {
        match self {
            Level::MediumExpert => 400_000,
            _ => 200_000,
        }
    }

    /// Gaussian action noise by default: diversity for the deterministic linear policies.
    pub fn default_action_noise(self) -> f32 {
        match self {
            Level::Medium | Level::Expert | Level::MediumExpert => 0.1,
            Level::Random | Level::MediumReplay => 0.0,
        }
    }
}

/// Bodies with locomotion datasets, as env-id stems (`<stem>-like-v0`).
pub const BODIES: [&str; 3] = ["hopper", "halfcheetah", "walker2d"];

/// A parsed locomotion dataset id.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LocomotionDatasetId {
    /// The dense-reward environment, e.g. `hopper-like-v0`.
    pub base_env_id: String,
    pub level: Level,
    pub delayed: bool,
}

impl LocomotionDatasetId {
    pub fn parse(id: &str) -> Option<Self> {
        let (rest, delayed) = match id.strip_suffix("-delayed") {
            Some(rest) => (rest, true),
            None => (id, false),
        };
        let rest = rest.strip_suffix("-v0")?;
        BODIES.iter().find_map(|body| {
            let level_name = rest.strip_prefix(body)?.strip_prefix("-like-")?;
            let level = Level::ALL.into_iter().find(|l| l.name() == level_name)?;
            Some(Self {
                base_env_id: format!("{body}-like-v0"),
                level,
                delayed,
            })
        })
    }

    /// The environment the data is evaluated in (`…-delayed` for delayed data).
    pub fn env_id(&self) -> String {
        if self.delayed {
            format!("{}-delayed", self.base_env_id)
        } else {
            self.base_env_id.clone()
        }
    }

    pub fn id(&self) -> String {
        let body = self.base_env_id.trim_end_matches("-like-v0");
        let suffix = if self.delayed { "-delayed" } else { "" };
        format!("{body}-like-{}-v0{suffix}", self.level.name())
    }
}

/// Every locomotion dataset id, in a stable order.
pub fn dataset_ids() -> Vec<String> {
    let mut ids = Vec::new();
    for body in BODIES {
        for level in Level::ALL {
            for delayed in [false, true] {
                ids.push(
                    LocomotionDatasetId {
                        base_env_id: format!("{body}-like-v0"),
                        level,
                        delayed,
                    }
                    .id(),
                );
            }
        }
    }
    ids
}
