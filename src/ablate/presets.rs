//! Budgets a table runs at: `smoke` (tests), `quick` (the default, 2 CPU cores), `paper`.

use serde::{Deserialize, Serialize};

/// Everything a preset decides; any field can be overridden (`ablate --set FIELD=VALUE`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Preset {
    pub name: String,
    /// `train --preset`: network sizes (`small` or `paper`).
    pub network: String,
    /// Gradient steps of every method (QDT's DT and its CQL stage too).
    pub steps: usize,
    /// Evaluate every this many steps (the last step is always evaluated).
    pub eval_every: usize,
    /// Evaluation episodes on maze2d (their returns are bimodal: reach-and-stay or nothing).
    pub maze_episodes: usize,
    pub locomotion_episodes: usize,
    /// The reported seeds (tuning used 100 and up; reported tables never do).
    pub seeds: Vec<u64>,
    /// Transitions per maze2d dataset (None: D4RL's sizes, `collect`'s default).
    pub maze_transitions: Option<usize>,
    /// Transitions per locomotion dataset (None: `collect`'s default).
    pub locomotion_transitions: Option<usize>,
    /// QT's critic width on the locomotion bodies (None: the network preset's, as wide as the
    /// policy). Passed to every QT cell on a locomotion dataset as `--set critic_hidden=N`.
    #[serde(default)]
    pub locomotion_critic_hidden: Option<usize>,
}

/// Every preset's name.
pub const PRESET_NAMES: [&str; 3] = ["smoke", "quick", "paper"];

/// The preset called `name`.
///
/// `quick` was chosen on tuning seeds 100–102 (issue 11's curves, small preset): on
/// maze2d-medium QT led DT by 33.6 to 10.5 at 3000 steps and by 34.9 to 11.3 at 5000, so 3000
/// steps keep the ordering at 60 % of the cost; maze returns are bimodal (462–580 or 0), so
/// 50 evaluation episodes per maze; 200k transitions per maze (every maze's data still
/// covers its cells) instead of D4RL's 1–4M. On the locomotion bodies QT's critic is 3×256
/// instead of the small preset's 3×64 (tuning seeds 100–102, hopper-like medium-replay, η 3:
/// at 3×64 the critic over-estimated the Monte-Carlo return by +118/+312/+15 and QT ended at
/// 11.8 ± 10.8 after 5k steps, 6.5 ± 2.1 at 3k; at 3×256 by +16/+7/+9, ending at 24.5 ± 4.8,
/// 12.5 ± 9.1 at 3k; DT 27.7 ± 2.4). 256 is the official critic width at paper size.
pub fn preset(name: &str) -> Result<Preset, String> {
    match name {
        "smoke" => Ok(Preset {
            name: "smoke".into(),
            network: "small".into(),
            steps: 20,
            eval_every: 20,
            maze_episodes: 2,
            locomotion_episodes: 1,
            seeds: vec![0],
            maze_transitions: Some(3_000),
            locomotion_transitions: Some(3_000),
            locomotion_critic_hidden: None,
        }),
        "quick" => Ok(Preset {
            name: "quick".into(),
            network: "small".into(),
            steps: 3_000,
            eval_every: 1_500,
            maze_episodes: 50,
            locomotion_episodes: 10,
            seeds: vec![0, 1, 2],
            maze_transitions: Some(200_000),
            locomotion_transitions: None,
            locomotion_critic_hidden: Some(256),
        }),
        "paper" => Ok(Preset {
            name: "paper".into(),
            network: "paper".into(),
            steps: 100_000,
            eval_every: 10_000,
            maze_episodes: 100,
            locomotion_episodes: 10,
            seeds: vec![0, 1, 2],
            maze_transitions: None,
            locomotion_transitions: None,
            locomotion_critic_hidden: None,
        }),
        other => Err(format!(
            "unknown preset `{other}`; known: {}",
            PRESET_NAMES.join(", ")
        )),
    }
}

impl Preset {
    pub fn is_maze(dataset: &str) -> bool {
        dataset.starts_with("maze2d-")
    }

    pub fn episodes(&self, dataset: &str) -> usize {
        if Self::is_maze(dataset) {
            self.maze_episodes
        } else {
            self.locomotion_episodes
        }
    }

    /// `train --set` overrides the preset adds to a cell of `method` on `dataset`.
    pub fn train_overrides(&self, method: &str, dataset: &str) -> Vec<String> {
        match self.locomotion_critic_hidden {
            Some(width) if method == "qt" && !Self::is_maze(dataset) => {
                vec![format!("critic_hidden={width}")]
            }
            _ => Vec::new(),
        }
    }

    pub fn transitions(&self, dataset: &str) -> Option<usize> {
        if Self::is_maze(dataset) {
            self.maze_transitions
        } else {
            self.locomotion_transitions
        }
    }

    /// `FIELD=VALUE` overrides on the preset's JSON form (VALUE in JSON; a bare word is a
    /// string).
    pub fn with_overrides(self, overrides: &[String]) -> Result<Self, String> {
        let preset = crate::overrides::apply_overrides(self, overrides, "preset field")?;
        if preset.steps == 0 || preset.eval_every == 0 || preset.seeds.is_empty() {
            return Err(
                "a preset needs positive steps and eval_every and at least one seed".into(),
            );
        }
        Ok(preset)
    }
}
