//! Budgets a table runs at: `smoke` (tests), `quick` (the default, 2 CPU cores), `paper`.

use qtbench_agent::Method;
use serde::{Deserialize, Serialize};

use super::tables::{Arg, Cell};

/// Everything a preset decides; any field can be overridden (`ablate --set FIELD=VALUE`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Preset {
    pub name: String,
    /// `train --preset`: network sizes (`small` or `paper`).
    pub network: String,
    /// Gradient steps of a method whose reference budget is the paper's 100k (QT, DT, BC,
    /// QDT's DT); every other method trains the same fraction of its own ([`Preset::schedule`]).
    pub steps: usize,
    /// Evaluate every this many of those steps (the last step is always evaluated); scaled
    /// with the steps for the other methods, so every run is evaluated as often.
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
    /// QT's η on dense-reward locomotion cells (None: `train`'s default, the paper's Table 9
    /// value). Passed as `--eta` to every such QT cell whose Q term trains the policy and that
    /// sets no η of its own; delayed-reward cells keep `train`'s 0.01 (the paper's setting).
    #[serde(default)]
    pub dense_locomotion_eta: Option<f64>,
}

/// Every preset's name.
pub const PRESET_NAMES: [&str; 3] = ["smoke", "quick", "paper"];

/// The paper's QT budget (100k gradient steps), which DT and BC train too: `Preset::steps`
/// counts in these, and a preset's budget fraction is `steps` over it.
pub const TRANSFORMER_REFERENCE_STEPS: usize = 100_000;

/// Gradient steps of `method`'s reference run, what its reference implementation trains:
/// the paper's 100k for the transformers (QT, DT, BC; QDT's DT), CORL's 1M for CQL, IQL and
/// TD3+BC. QDT's CQL stage is a CQL run ([`Preset::cql_stage_schedule`]).
pub fn reference_steps(method: Method) -> usize {
    match method {
        Method::Cql | Method::Iql | Method::Td3Bc => 1_000_000,
        Method::Qt | Method::Dt | Method::Bc | Method::Qdt => TRANSFORMER_REFERENCE_STEPS,
    }
}

/// How many gradient steps a run trains and how often it is evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    pub steps: usize,
    pub eval_every: usize,
}

/// The preset called `name`.
///
/// `quick` was chosen on tuning seeds 100–102, which no reported table uses: its steps,
/// evaluation episodes, data size, the bodies' critic width and the dense bodies' η, each with
/// the measurement that decided it, are in docs/ablations.md#presets.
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
            dense_locomotion_eta: None,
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
            // train's small preset on the bodies: one source for both.
            locomotion_critic_hidden: Some(qtbench_agent::presets::SMALL_LOCOMOTION_CRITIC_HIDDEN),
            dense_locomotion_eta: Some(qtbench_agent::presets::SMALL_DENSE_LOCOMOTION_ETA),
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
            dense_locomotion_eta: None,
        }),
        other => Err(format!(
            "unknown preset `{other}`; known: {}",
            PRESET_NAMES.join(", ")
        )),
    }
}

impl Preset {
    /// The budget rule: every method trains the same fraction of its own reference budget
    /// ([`reference_steps`]), `steps / 100k`, evaluated at the same fractions of its run.
    pub fn budget_fraction(&self) -> f64 {
        self.steps as f64 / TRANSFORMER_REFERENCE_STEPS as f64
    }

    /// `method`'s schedule under the budget rule (QDT: its DT's).
    pub fn schedule(&self, method: Method) -> Schedule {
        let scale = |n: usize| {
            let scaled =
                n as u128 * reference_steps(method) as u128 / TRANSFORMER_REFERENCE_STEPS as u128;
            (scaled as usize).max(1)
        };
        Schedule {
            steps: scale(self.steps),
            eval_every: scale(self.eval_every),
        }
    }

    /// QDT's CQL stage trains as a CQL cell does, so the two share one run.
    pub fn cql_stage_schedule(&self) -> Schedule {
        self.schedule(Method::Cql)
    }

    /// The rule and each method's steps, in one sentence for reports and `ablate list`.
    pub fn budget_description(&self) -> String {
        let percent = format!("{:.3}", 100.0 * self.budget_fraction());
        let percent = percent.trim_end_matches('0').trim_end_matches('.');
        format!(
            "every method trains {percent:.3}% of its reference budget: QT, DT, BC and QDT's DT {} steps (of the paper's 100k), \
             CQL, QDT's CQL stage, IQL and TD3+BC {} steps (of CORL's 1M), evaluated every {} and {} steps respectively",
            self.schedule(Method::Qt).steps,
            self.schedule(Method::Cql).steps,
            self.schedule(Method::Qt).eval_every,
            self.schedule(Method::Cql).eval_every,
        )
    }

    pub fn is_maze(dataset: &str) -> bool {
        qtbench_envs::EnvFamily::is_maze(dataset)
    }

    pub fn episodes(&self, dataset: &str) -> usize {
        if Self::is_maze(dataset) {
            self.maze_episodes
        } else {
            self.locomotion_episodes
        }
    }

    /// The `train` flags the preset adds to `cell` (before the cell's own).
    pub fn train_flags(&self, cell: &Cell) -> Vec<String> {
        let mut flags = Vec::new();
        if cell.method != Method::Qt || Self::is_maze(&cell.dataset) {
            return flags;
        }
        if let Some(width) = self.locomotion_critic_hidden {
            flags.extend(["--set".to_string(), format!("critic_hidden={width}")]);
        }
        let has = |flag: &str| cell.args.iter().any(|a| *a == Arg::Plain(flag.into()));
        let delayed = cell.dataset.ends_with(qtbench_datasets::DELAYED_SUFFIX);
        if let Some(eta) = self.dense_locomotion_eta {
            if !delayed && !has("--eta") && !has("--no-train-q") {
                flags.extend(["--eta".to_string(), eta.to_string()]);
            }
        }
        flags
    }

    /// `field=value` for every field where this preset differs from the named preset it
    /// started from, sorted, the seeds aside (a seed subset is the same table): so a table run
    /// with overrides keeps its records apart from the named preset's.
    pub fn overridden_fields(&self) -> Vec<String> {
        let (Ok(base), Ok(serde_json::Value::Object(mine))) =
            (preset(&self.name), serde_json::to_value(self))
        else {
            return Vec::new();
        };
        let base = serde_json::to_value(base).expect("a preset serialises");
        let mut fields: Vec<String> = mine
            .iter()
            .filter(|(key, value)| *key != "seeds" && base.get(key.as_str()) != Some(value))
            .map(|(key, value)| match value {
                serde_json::Value::String(text) => format!("{key}={text}"),
                other => format!("{key}={other}"),
            })
            .collect();
        fields.sort();
        fields
    }

    /// The preset's directory name under a table's results: `quick`, or
    /// `quick+steps=5000` when fields are overridden.
    pub fn variant_name(&self) -> String {
        std::iter::once(self.name.clone())
            .chain(self.overridden_fields())
            .collect::<Vec<_>>()
            .join("+")
    }

    /// The directory name of the preset's datasets of `dataset`: the preset's name, unless an
    /// override changes this dataset's size (`quick+transitions=50000`), so data collected at
    /// one size is never trained on as another.
    pub fn dataset_variant(&self, dataset: &str) -> String {
        let named = preset(&self.name).ok().map(|p| p.transitions(dataset));
        match (named, self.transitions(dataset)) {
            (Some(named), mine) if named != mine => {
                format!("{}+transitions={}", self.name, self.size_label(dataset))
            }
            _ => self.name.clone(),
        }
    }

    /// The size of `dataset` at this preset, as names and keys spell it (`default`: collect's).
    pub fn size_label(&self, dataset: &str) -> String {
        self.transitions(dataset)
            .map_or("default".to_string(), |n| n.to_string())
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
