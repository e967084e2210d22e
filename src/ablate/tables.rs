//! The paper's ablation tables as data: one definition each, cells as in the paper.

use qtbench_agent::Method;

/// One `train` argument of a cell; RTG targets that depend on the dataset's expert return are
/// resolved once the dataset exists.
#[derive(Debug, Clone, PartialEq)]
pub enum Arg {
    Plain(String),
    /// `--set rtg_targets=[f · expert return]`: the paper's fixed RTG scaled to this suite.
    RtgFraction(f64),
}

/// One cell: a method with its flags on a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub row: String,
    pub column: String,
    /// `collect` id of the dataset.
    pub dataset: String,
    /// `train --method`.
    pub method: Method,
    pub args: Vec<Arg>,
    /// The paper's number for this cell (normalised score, mean over 3 seeds).
    pub paper: Option<f64>,
}

impl Cell {
    /// A file-name-safe id, unique within its table.
    pub fn slug(&self) -> String {
        format!("{}--{}", self.row, self.column)
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                    c
                } else {
                    '_'
                }
            })
            .collect()
    }
}

/// A table: its cells in reading order (rows, then columns).
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub name: &'static str,
    pub title: &'static str,
    pub rows: Vec<String>,
    pub columns: Vec<String>,
    pub cells: Vec<Cell>,
    /// Columns the paper's table does not have (no number of its own to compare with).
    pub beyond_paper: Vec<String>,
    /// Named groups of rows the report averages over, as the paper's Table 1 averages its
    /// Gym and Maze2D parts (empty: no averages).
    pub parts: Vec<(String, Vec<String>)>,
    /// What the table compares, for its aggregate statistics: its columns (methods, η) with
    /// the rows as strata, or its rows (methods, components) with the columns as strata.
    pub arms: ArmAxis,
}

/// Which of a table's axes holds the arms its aggregate statistics compare.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmAxis {
    Columns,
    Rows,
}

impl Table {
    pub fn cell(&self, row: &str, column: &str) -> Option<&Cell> {
        self.cells
            .iter()
            .find(|c| c.row == row && c.column == column)
    }

    /// Datasets the table trains on, in first-use order.
    pub fn datasets(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for c in &self.cells {
            if !out.contains(&c.dataset) {
                out.push(c.dataset.clone());
            }
        }
        out
    }
}

/// Every table's name, in `ablate list` order.
pub const TABLE_NAMES: [&str; 9] = [
    "main",
    "stitching",
    "sparse-reward",
    "protocol",
    "stitch-data",
    "components",
    "eta",
    "horizon",
    "rtg",
];

/// The table called `name`.
pub fn table(name: &str) -> Result<Table, String> {
    match name {
        "main" => Ok(main_results()),
        "stitching" => Ok(stitching()),
        "sparse-reward" => Ok(sparse_reward()),
        "protocol" => Ok(protocol()),
        "stitch-data" => Ok(stitch_data()),
        "components" => Ok(components()),
        "eta" => Ok(eta()),
        "horizon" => Ok(horizon()),
        "rtg" => Ok(rtg()),
        other => Err(format!(
            "unknown table `{other}`; known: {}",
            TABLE_NAMES.join(", ")
        )),
    }
}

fn plain(args: &[&str]) -> Vec<Arg> {
    args.iter().map(|a| Arg::Plain(a.to_string())).collect()
}

/// Builds a table from rows (label, dataset, paper numbers per column, missing ones None) and
/// columns (label, method, args).
fn grid(
    name: &'static str,
    title: &'static str,
    rows: &[(&str, &str, &[Option<f64>])],
    columns: &[(&str, Method, &[&str])],
) -> Table {
    let mut cells = Vec::new();
    for (row, dataset, paper) in rows {
        for (i, (column, method, args)) in columns.iter().enumerate() {
            cells.push(Cell {
                row: row.to_string(),
                column: column.to_string(),
                dataset: dataset.to_string(),
                method: *method,
                args: plain(args),
                paper: paper.get(i).copied().flatten(),
            });
        }
    }
    Table {
        name,
        title,
        rows: rows.iter().map(|r| r.0.to_string()).collect(),
        columns: columns.iter().map(|c| c.0.to_string()).collect(),
        cells,
        beyond_paper: Vec::new(),
        parts: Vec::new(),
        arms: ArmAxis::Columns,
    }
}

/// The one-step value methods the paper's Table 1 has but its stitching and sparse-reward
/// tables do not: extra columns there, marked beyond the paper.
const ONE_STEP_COLUMNS: [(&str, Method, &[&str]); 2] =
    [("IQL", Method::Iql, &[]), ("TD3+BC", Method::Td3Bc, &[])];

/// `columns` followed by [`ONE_STEP_COLUMNS`], and the table marking those beyond the paper.
fn with_one_step_columns<'a>(
    columns: &[(&'a str, Method, &'a [&'a str])],
) -> Vec<(&'a str, Method, &'a [&'a str])> {
    columns.iter().chain(&ONE_STEP_COLUMNS).copied().collect()
}

fn mark_one_step_columns(mut table: Table) -> Table {
    table.beyond_paper = ONE_STEP_COLUMNS.iter().map(|c| c.0.to_string()).collect();
    table
}

const BASELINE_COLUMNS: [(&str, Method, &[&str]); 4] = [
    ("CQL", Method::Cql, &[]),
    ("DT", Method::Dt, &[]),
    ("QDT", Method::Qdt, &[]),
    ("QT", Method::Qt, &[]),
];

/// Table 1's Gym and Maze2D parts: every method on the locomotion bodies' medium-expert,
/// medium and medium-replay data (dense reward) and on the sparse mazes. The paper's Table 1
/// has no QDT on Gym; its other numbers are kept for each cell.
fn main_results() -> Table {
    // Paper numbers in column order: BC, CQL, IQL, TD3+BC, DT, QDT, QT.
    const N: Option<f64> = None;
    let gym: [(&str, &str, [Option<f64>; 7]); 9] = [
        (
            "halfcheetah-medium-expert",
            "halfcheetah-like-medium-expert-v0",
            [
                Some(55.2),
                Some(91.6),
                Some(86.7),
                Some(90.7),
                Some(86.8),
                N,
                Some(96.1),
            ],
        ),
        (
            "hopper-medium-expert",
            "hopper-like-medium-expert-v0",
            [
                Some(52.5),
                Some(105.4),
                Some(91.5),
                Some(98.0),
                Some(107.6),
                N,
                Some(113.4),
            ],
        ),
        (
            "walker2d-medium-expert",
            "walker2d-like-medium-expert-v0",
            [
                Some(107.5),
                Some(108.8),
                Some(109.6),
                Some(110.1),
                Some(108.1),
                N,
                Some(112.6),
            ],
        ),
        (
            "halfcheetah-medium",
            "halfcheetah-like-medium-v0",
            [
                Some(42.6),
                Some(49.2),
                Some(47.4),
                Some(48.4),
                Some(42.6),
                N,
                Some(51.4),
            ],
        ),
        (
            "hopper-medium",
            "hopper-like-medium-v0",
            [
                Some(52.9),
                Some(69.4),
                Some(66.3),
                Some(59.3),
                Some(67.6),
                N,
                Some(96.9),
            ],
        ),
        (
            "walker2d-medium",
            "walker2d-like-medium-v0",
            [
                Some(75.3),
                Some(83.0),
                Some(78.3),
                Some(83.7),
                Some(74.0),
                N,
                Some(88.8),
            ],
        ),
        (
            "halfcheetah-medium-replay",
            "halfcheetah-like-medium-replay-v0",
            [
                Some(36.6),
                Some(45.5),
                Some(44.2),
                Some(44.6),
                Some(36.6),
                N,
                Some(48.9),
            ],
        ),
        (
            "hopper-medium-replay",
            "hopper-like-medium-replay-v0",
            [
                Some(18.1),
                Some(95.0),
                Some(94.7),
                Some(60.9),
                Some(82.7),
                N,
                Some(102.0),
            ],
        ),
        (
            "walker2d-medium-replay",
            "walker2d-like-medium-replay-v0",
            [
                Some(32.3),
                Some(77.2),
                Some(73.9),
                Some(81.8),
                Some(79.4),
                N,
                Some(98.5),
            ],
        ),
    ];
    let mazes: [(&str, &str, [f64; 7]); 3] = [
        (
            "maze2d-umaze",
            "maze2d-umaze-v1",
            [88.9, 94.7, 42.1, 14.8, 31.0, 57.3, 105.4],
        ),
        (
            "maze2d-medium",
            "maze2d-medium-v1",
            [38.3, 41.8, 34.9, 62.1, 8.2, 13.3, 172.0],
        ),
        (
            "maze2d-large",
            "maze2d-large-v1",
            [1.5, 49.6, 61.7, 88.6, 2.3, 31.0, 240.1],
        ),
    ];
    let mazes = mazes.map(|(r, d, p)| (r, d, p.map(Some)));
    let rows: Vec<(&str, &str, &[Option<f64>])> = gym
        .iter()
        .chain(&mazes)
        .map(|(r, d, p)| (*r, *d, &p[..]))
        .collect();
    let columns: [(&str, Method, &[&str]); 7] = [
        ("BC", Method::Bc, &[]),
        ("CQL", Method::Cql, &[]),
        ("IQL", Method::Iql, &[]),
        ("TD3+BC", Method::Td3Bc, &[]),
        ("DT", Method::Dt, &[]),
        ("QDT", Method::Qdt, &[]),
        ("QT", Method::Qt, &[]),
    ];
    let mut table = grid(
        "main",
        "Table 1: Gym (locomotion bodies, dense reward) and Maze2D (sparse reward)",
        &rows,
        &columns,
    );
    table.parts = vec![
        (
            "Gym".to_string(),
            gym.iter().map(|g| g.0.to_string()).collect(),
        ),
        (
            "Maze2D".to_string(),
            mazes.iter().map(|m| m.0.to_string()).collect(),
        ),
    ];
    table
}

/// Table 4: stitching on maze2d, sparse and dense rewards.
fn stitching() -> Table {
    let rows = [
        ("open", "maze2d-open-v0", [216.7, 196.4, 190.1, 497.9]),
        ("umaze", "maze2d-umaze-v1", [94.7, 31.0, 57.3, 105.4]),
        ("medium", "maze2d-medium-v1", [41.8, 8.2, 13.3, 172.0]),
        ("large", "maze2d-large-v1", [49.6, 2.3, 31.0, 240.1]),
        (
            "open-dense",
            "maze2d-open-dense-v0",
            [307.6, 346.2, 325.7, 608.4],
        ),
        (
            "umaze-dense",
            "maze2d-umaze-dense-v1",
            [72.7, -6.8, 58.6, 103.1],
        ),
        (
            "medium-dense",
            "maze2d-medium-dense-v1",
            [70.9, 31.5, 42.3, 111.9],
        ),
        (
            "large-dense",
            "maze2d-large-dense-v1",
            [90.9, 45.3, 62.2, 177.2],
        ),
    ]
    .map(|(r, d, p)| (r, d, p.map(Some)));
    let rows: Vec<(&str, &str, &[Option<f64>])> =
        rows.iter().map(|(r, d, p)| (*r, *d, &p[..])).collect();
    mark_one_step_columns(grid(
        "stitching",
        "Table 4: stitching (maze2d, sparse and dense reward)",
        &rows,
        &with_one_step_columns(&BASELINE_COLUMNS),
    ))
}

/// Table 5: delayed (sparse) and dense rewards on the locomotion bodies, columns in the
/// paper's order.
fn sparse_reward() -> Table {
    // Paper numbers: (delayed DT, CQL, QDT, QT), (dense DT, CQL, QDT, QT).
    let paper: [(&str, &str, [f64; 4], [f64; 4]); 6] = [
        (
            "halfcheetah-medium",
            "halfcheetah-like-medium-v0",
            [42.2, 1.0, 42.4, 43.3],
            [42.6, 49.2, 42.3, 51.4],
        ),
        (
            "hopper-medium",
            "hopper-like-medium-v0",
            [57.3, 23.3, 50.7, 72.7],
            [67.6, 69.4, 66.5, 96.3],
        ),
        (
            "walker2d-medium",
            "walker2d-like-medium-v0",
            [69.9, 0.0, 63.7, 80.7],
            [74.0, 83.0, 67.1, 88.8],
        ),
        (
            "halfcheetah-medium-replay",
            "halfcheetah-like-medium-replay-v0",
            [33.0, 7.8, 32.8, 42.5],
            [36.6, 45.5, 35.6, 48.9],
        ),
        (
            "hopper-medium-replay",
            "hopper-like-medium-replay-v0",
            [50.8, 7.7, 38.7, 94.2],
            [82.7, 95.0, 52.1, 102.0],
        ),
        (
            "walker2d-medium-replay",
            "walker2d-like-medium-replay-v0",
            [51.6, 3.2, 29.6, 78.5],
            [66.6, 77.2, 58.2, 98.5],
        ),
    ];
    let columns: [(&str, Method, &[&str]); 4] = [
        ("DT", Method::Dt, &[]),
        ("CQL", Method::Cql, &[]),
        ("QDT", Method::Qdt, &[]),
        ("QT", Method::Qt, &[]),
    ];
    let mut rows: Vec<(String, String, [Option<f64>; 4])> = Vec::new();
    for (label, dataset, delayed, dense) in paper {
        rows.push((
            format!("{label} delayed"),
            format!("{dataset}-delayed"),
            delayed.map(Some),
        ));
        rows.push((
            format!("{label} dense"),
            dataset.to_string(),
            dense.map(Some),
        ));
    }
    let rows: Vec<(&str, &str, &[Option<f64>])> = rows
        .iter()
        .map(|(r, d, p)| (r.as_str(), d.as_str(), &p[..]))
        .collect();
    mark_one_step_columns(grid(
        "sparse-reward",
        "Table 5: delayed (sparse) vs dense reward on the locomotion bodies",
        &rows,
        &with_one_step_columns(&columns),
    ))
}

/// How many 10-episode evaluations the official QT code's run of `dataset` makes (its
/// `run.sh` and `experiment.py`): one after each 1000-step iteration until
/// `iter >= early_epoch`, so 51 on maze2d (`--early_epoch 50`) and 101 on the bodies (the
/// default `--early_epoch 100`; halfcheetah-medium-expert alone runs 10 iterations of 10000).
pub fn official_evaluations(dataset: &str) -> usize {
    if qtbench_envs::EnvFamily::is_maze(dataset) {
        51
    } else if dataset.starts_with("halfcheetah-like-medium-expert") {
        10
    } else {
        101
    }
}

/// The paper's protocol beside qtbench's: the stitching table's eight mazes and Table 5's six
/// dense-reward bodies, for QT, DT and IQL, every run also evaluated on the official code's
/// schedule ([`official_evaluations`] evaluations of 10 episodes), so each cell reports the
/// last evaluation, the best of the main ones and the paper's best of the short ones. The
/// paper numbers are Table 4's and Table 5's (QT, DT) and Table 1's (IQL, where it has them).
fn protocol() -> Table {
    const N: Option<f64> = None;
    // (row, dataset, paper: QT, DT, IQL)
    let rows: [(&str, &str, [Option<f64>; 3]); 14] = [
        ("open", "maze2d-open-v0", [Some(497.9), Some(196.4), N]),
        (
            "umaze",
            "maze2d-umaze-v1",
            [Some(105.4), Some(31.0), Some(42.1)],
        ),
        (
            "medium",
            "maze2d-medium-v1",
            [Some(172.0), Some(8.2), Some(34.9)],
        ),
        (
            "large",
            "maze2d-large-v1",
            [Some(240.1), Some(2.3), Some(61.7)],
        ),
        (
            "open-dense",
            "maze2d-open-dense-v0",
            [Some(608.4), Some(346.2), N],
        ),
        (
            "umaze-dense",
            "maze2d-umaze-dense-v1",
            [Some(103.1), Some(-6.8), N],
        ),
        (
            "medium-dense",
            "maze2d-medium-dense-v1",
            [Some(111.9), Some(31.5), N],
        ),
        (
            "large-dense",
            "maze2d-large-dense-v1",
            [Some(177.2), Some(45.3), N],
        ),
        (
            "halfcheetah-medium",
            "halfcheetah-like-medium-v0",
            [Some(51.4), Some(42.6), Some(47.4)],
        ),
        (
            "hopper-medium",
            "hopper-like-medium-v0",
            [Some(96.3), Some(67.6), Some(66.3)],
        ),
        (
            "walker2d-medium",
            "walker2d-like-medium-v0",
            [Some(88.8), Some(74.0), Some(78.3)],
        ),
        (
            "halfcheetah-medium-replay",
            "halfcheetah-like-medium-replay-v0",
            [Some(48.9), Some(36.6), Some(44.2)],
        ),
        (
            "hopper-medium-replay",
            "hopper-like-medium-replay-v0",
            [Some(102.0), Some(82.7), Some(94.7)],
        ),
        (
            "walker2d-medium-replay",
            "walker2d-like-medium-replay-v0",
            [Some(98.5), Some(66.6), Some(73.9)],
        ),
    ];
    let columns = [("QT", Method::Qt), ("DT", Method::Dt), ("IQL", Method::Iql)];
    let mut cells = Vec::new();
    for (row, dataset, paper) in rows {
        let evaluations = official_evaluations(dataset).to_string();
        for ((column, method), paper) in columns.iter().zip(paper) {
            cells.push(Cell {
                row: row.to_string(),
                column: column.to_string(),
                dataset: dataset.to_string(),
                method: *method,
                args: plain(&["--paper-evals", &evaluations]),
                paper,
            });
        }
    }
    let mazes = rows[..8].iter().map(|r| r.0.to_string()).collect();
    let bodies = rows[8..].iter().map(|r| r.0.to_string()).collect();
    Table {
        name: "protocol",
        title: "The paper's protocol beside ours: last, best, and the official schedule's best",
        rows: rows.iter().map(|r| r.0.to_string()).collect(),
        columns: columns.iter().map(|c| c.0.to_string()).collect(),
        cells,
        beyond_paper: Vec::new(),
        parts: vec![("Maze2D".to_string(), mazes), ("Gym".to_string(), bodies)],
        arms: ArmAxis::Columns,
    }
}

/// Table 4's question asked with data that need stitching: each maze's D4RL-style data (long
/// planner runs, some of which pass through the goal) against its stitch data (200-step pieces
/// of at most four cell moves), every run judged on the maze's stitching tasks (starts six or
/// more moves from the goal), so the two rows of a maze differ only in the data's structure.
/// Sparse reward; no paper numbers (the paper has no such data).
fn stitch_data() -> Table {
    let mut columns: Vec<(&str, Method)> = BASELINE_COLUMNS.iter().map(|c| (c.0, c.1)).collect();
    columns.extend(ONE_STEP_COLUMNS.iter().map(|c| (c.0, c.1)));
    let mut rows = Vec::new();
    let mut cells = Vec::new();
    for maze in qtbench_envs::maze2d::STITCH_LAYOUT_NAMES {
        let version = qtbench_envs::maze2d::MazeLayout::by_name(maze)
            .expect("a built-in layout")
            .version;
        let tasks = format!("maze2d-{maze}-stitch-v0");
        let d4rl = format!("maze2d-{maze}-v{version}");
        for (row, dataset, args) in [
            (
                format!("{maze} D4RL-style"),
                d4rl,
                plain(&["--eval-env", &tasks]),
            ),
            (format!("{maze} stitch"), tasks.clone(), Vec::new()),
        ] {
            for (column, method) in &columns {
                cells.push(Cell {
                    row: row.clone(),
                    column: column.to_string(),
                    dataset: dataset.clone(),
                    method: *method,
                    args: args.clone(),
                    paper: None,
                });
            }
            rows.push(row);
        }
    }
    Table {
        name: "stitch-data",
        title: "Stitching that only stitching solves: D4RL-style against stitch data (maze2d, sparse, stitching tasks)",
        rows,
        columns: columns.iter().map(|c| c.0.to_string()).collect(),
        cells,
        beyond_paper: Vec::new(),
        parts: Vec::new(),
        arms: ArmAxis::Columns,
    }
}

/// Table 3: QT's components on walker2d-like medium-replay. Every row is `train --method qt`
/// with parts switched off, so the rows differ only in the components (BC's policy is the
/// same transformer without return tokens, trained with QT's optimiser, not `--method bc`'s
/// Decision-Transformer settings). A return-free policy proposes one action whatever the RTG,
/// so its "inference with Q" has a single candidate to score.
fn components() -> Table {
    const BC: &str = "condition_on_return=false";
    let rows: [(&str, &[&str], f64); 7] = [
        (
            "1 BC, no Q",
            &["--set", BC, "--no-train-q", "--no-infer-q"],
            32.3,
        ),
        ("2 BC + n-step Q, train and infer", &["--set", BC], 82.2),
        ("3 CTP, no Q", &["--no-train-q", "--no-infer-q"], 79.4),
        ("4 CTP + n-step Q, infer only", &["--no-train-q"], 87.6),
        ("5 CTP + n-step Q, train only", &["--no-infer-q"], 97.7),
        (
            "6 CTP + 1-step Q, train and infer",
            &["--target", "one-step"],
            85.6,
        ),
        ("7 CTP + n-step Q, train and infer (QT)", &[], 98.5),
    ];
    let column = "walker2d-medium-replay";
    Table {
        name: "components",
        title: "Table 3: QT's components (walker2d-like medium-replay, dense reward)",
        rows: rows.iter().map(|r| r.0.to_string()).collect(),
        columns: vec![column.to_string()],
        cells: rows
            .iter()
            .map(|(row, args, paper)| Cell {
                row: row.to_string(),
                column: column.to_string(),
                dataset: "walker2d-like-medium-replay-v0".to_string(),
                method: Method::Qt,
                args: plain(args),
                paper: Some(*paper),
            })
            .collect(),
        beyond_paper: Vec::new(),
        parts: Vec::new(),
        arms: ArmAxis::Rows,
    }
}

/// Table 10: η on walker2d-like medium-replay, dense and delayed.
fn eta() -> Table {
    let etas = ["0.01", "0.1", "1", "2", "3"];
    let paper = [
        (
            "dense",
            "walker2d-like-medium-replay-v0",
            [88.0, 89.2, 95.4, 98.5, 98.4],
        ),
        (
            "delayed",
            "walker2d-like-medium-replay-v0-delayed",
            [78.5, 72.3, 7.0, 8.5, 10.6],
        ),
    ];
    let mut cells = Vec::new();
    for (row, dataset, numbers) in paper {
        for (eta, number) in etas.iter().zip(numbers) {
            cells.push(Cell {
                row: row.to_string(),
                column: format!("η {eta}"),
                dataset: dataset.to_string(),
                method: Method::Qt,
                args: plain(&["--eta", eta]),
                paper: Some(number),
            });
        }
    }
    Table {
        name: "eta",
        title: "Table 10: η on walker2d-like medium-replay",
        rows: paper.iter().map(|p| p.0.to_string()).collect(),
        columns: etas.iter().map(|e| format!("η {e}")).collect(),
        cells,
        beyond_paper: Vec::new(),
        parts: Vec::new(),
        arms: ArmAxis::Columns,
    }
}

/// Figure 3: context length K, DT and QT, on walker2d-like medium-replay.
fn horizon() -> Table {
    let ks = ["10", "20", "40", "80"];
    let mut cells = Vec::new();
    for method in [Method::Dt, Method::Qt] {
        for k in ks {
            cells.push(Cell {
                row: method.as_str().to_uppercase(),
                column: format!("K {k}"),
                dataset: "walker2d-like-medium-replay-v0".to_string(),
                method,
                args: plain(&["--context", k]),
                paper: None,
            });
        }
    }
    Table {
        name: "horizon",
        title: "Figure 3: context length K on walker2d-like medium-replay",
        rows: vec!["DT".into(), "QT".into()],
        columns: ks.iter().map(|k| format!("K {k}")).collect(),
        cells,
        beyond_paper: Vec::new(),
        parts: Vec::new(),
        arms: ArmAxis::Rows,
    }
}

/// D4RL's walker2d expert return, which the paper's fixed RTGs (1000…5000) are relative to.
const D4RL_WALKER2D_EXPERT: f64 = 4592.3;

/// Table 13: fixed RTG targets vs inference with Q. QT* trains with Q and acts on one RTG;
/// DT is the plain CTP; the last column chooses among the RTG candidates with Q (QT*'s is full
/// QT, DT's the CTP with a critic trained beside it but not in its loss).
fn rtg() -> Table {
    let dataset = "walker2d-like-medium-replay-v0";
    let targets = [1000.0, 2000.0, 3000.0, 4000.0, 5000.0];
    let paper_qt = [51.0, 68.6, 95.3, 96.3, 97.2, 98.5];
    let paper_dt = [32.4, 58.8, 75.7, 79.4, 77.0, 87.6];
    let mut columns: Vec<String> = targets.iter().map(|t| format!("RTG {t}")).collect();
    columns.push("infer with Q".to_string());
    let mut cells = Vec::new();
    for (row, paper) in [("QT*", paper_qt), ("DT", paper_dt)] {
        for (i, target) in targets.iter().enumerate() {
            let mut args = match row {
                "QT*" => plain(&["--no-infer-q"]),
                _ => plain(&["--no-train-q", "--no-infer-q"]),
            };
            args.push(Arg::RtgFraction(target / D4RL_WALKER2D_EXPERT));
            cells.push(Cell {
                row: row.to_string(),
                column: columns[i].clone(),
                dataset: dataset.to_string(),
                method: Method::Qt,
                args,
                paper: Some(paper[i]),
            });
        }
        cells.push(Cell {
            row: row.to_string(),
            column: "infer with Q".to_string(),
            dataset: dataset.to_string(),
            method: Method::Qt,
            args: if row == "QT*" {
                Vec::new()
            } else {
                plain(&["--no-train-q"])
            },
            paper: Some(paper[5]),
        });
    }
    Table {
        name: "rtg",
        title: "Table 13: fixed RTG targets vs inference with Q (walker2d-like medium-replay)",
        rows: vec!["QT*".into(), "DT".into()],
        columns,
        cells,
        beyond_paper: Vec::new(),
        parts: Vec::new(),
        arms: ArmAxis::Rows,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_table_has_one_cell_per_row_and_column_with_unique_slugs() {
        for name in TABLE_NAMES {
            let t = table(name).unwrap();
            assert_eq!(t.cells.len(), t.rows.len() * t.columns.len(), "{name}");
            for row in &t.rows {
                for column in &t.columns {
                    assert!(t.cell(row, column).is_some(), "{name}: {row} × {column}");
                }
            }
            let mut slugs: Vec<String> = t.cells.iter().map(Cell::slug).collect();
            slugs.sort();
            slugs.dedup();
            assert_eq!(slugs.len(), t.cells.len(), "{name}");
        }
        assert!(table("nope").unwrap_err().contains("stitching"));
    }

    #[test]
    fn table_one_has_every_method_on_every_body_and_maze_with_the_papers_numbers() {
        let t = table("main").unwrap();
        assert_eq!(t.rows.len(), 12);
        assert_eq!(
            t.columns,
            ["BC", "CQL", "IQL", "TD3+BC", "DT", "QDT", "QT"].map(String::from)
        );
        let qt = t.cell("hopper-medium-replay", "QT").unwrap();
        assert_eq!(qt.dataset, "hopper-like-medium-replay-v0");
        assert_eq!(qt.paper, Some(102.0));
        let td3bc = t.cell("maze2d-large", "TD3+BC").unwrap();
        assert_eq!((td3bc.method.as_str(), td3bc.paper), ("td3bc", Some(88.6)));
        assert_eq!(t.cell("maze2d-umaze", "BC").unwrap().paper, Some(88.9));
        assert_eq!(
            t.cell("walker2d-medium-expert", "IQL").unwrap().paper,
            Some(109.6)
        );
        // Table 1 has no QDT on Gym.
        assert_eq!(t.cell("halfcheetah-medium", "QDT").unwrap().paper, None);
        assert_eq!(t.cell("maze2d-medium", "QDT").unwrap().paper, Some(13.3));
        // Its Maze2D part is the sparse mazes, the stitching table's cells.
        assert!(t.datasets().contains(&"maze2d-medium-v1".to_string()));
        assert!(!t
            .datasets()
            .iter()
            .any(|d| d.ends_with("-delayed") || d.contains("dense")));
        let parts: Vec<(&str, usize)> =
            t.parts.iter().map(|(n, r)| (n.as_str(), r.len())).collect();
        assert_eq!(parts, [("Gym", 9), ("Maze2D", 3)]);
        for (_, rows) in &t.parts {
            assert!(rows.iter().all(|r| t.rows.contains(r)));
        }
    }

    #[test]
    fn stitching_and_sparse_reward_carry_the_one_step_methods_beyond_the_paper() {
        for name in ["stitching", "sparse-reward"] {
            let t = table(name).unwrap();
            assert_eq!(
                t.beyond_paper,
                ["IQL", "TD3+BC"].map(String::from),
                "{name}"
            );
            for column in &t.beyond_paper {
                assert!(t
                    .cells
                    .iter()
                    .filter(|c| &c.column == column)
                    .all(|c| c.paper.is_none()));
            }
            // The paper's own columns keep their numbers.
            assert!(t
                .cells
                .iter()
                .filter(|c| c.method == "qt")
                .all(|c| c.paper.is_some()));
        }
        assert!(table("eta").unwrap().beyond_paper.is_empty());
    }

    #[test]
    fn the_stitching_table_carries_the_papers_numbers() {
        let t = table("stitching").unwrap();
        assert_eq!(t.cells.len(), 48);
        let qt = t.cell("medium", "QT").unwrap();
        assert_eq!(qt.dataset, "maze2d-medium-v1");
        assert_eq!(qt.paper, Some(172.0));
        assert_eq!(t.cell("umaze-dense", "DT").unwrap().paper, Some(-6.8));
        let t = table("sparse-reward").unwrap();
        let cell = t.cell("walker2d-medium-replay delayed", "CQL").unwrap();
        assert_eq!(cell.dataset, "walker2d-like-medium-replay-v0-delayed");
        assert_eq!(cell.paper, Some(3.2));
        let t = table("components").unwrap();
        assert_eq!(t.cells.len(), 7);
        let bc_q = &t.cells[1];
        assert_eq!(bc_q.paper, Some(82.2));
        assert_eq!(bc_q.args, plain(&["--set", "condition_on_return=false"]));
        assert!(t.cells.iter().all(|c| c.method == "qt"));
    }

    #[test]
    fn the_protocol_table_reruns_the_stitching_mazes_and_dense_bodies_on_the_official_schedule() {
        let protocol = table("protocol").unwrap();
        let stitching = table("stitching").unwrap();
        let sparse = table("sparse-reward").unwrap();
        let main = table("main").unwrap();
        assert_eq!(protocol.cells.len(), 14 * 3);
        assert_eq!(protocol.rows[..8], stitching.rows[..]);
        for cell in &protocol.cells {
            let evaluations = if cell.dataset.starts_with("maze2d-") {
                "51"
            } else {
                "101"
            };
            assert_eq!(
                cell.args,
                plain(&["--paper-evals", evaluations]),
                "{cell:?}"
            );
            // QT and DT: Table 4's or Table 5's dense number for the same dataset; IQL:
            // Table 1's, where it has one.
            let source = if cell.method == Method::Iql {
                main.cells
                    .iter()
                    .find(|c| c.dataset == cell.dataset && c.method == Method::Iql)
            } else {
                stitching
                    .cells
                    .iter()
                    .chain(&sparse.cells)
                    .find(|c| c.dataset == cell.dataset && c.column == cell.column)
            };
            assert_eq!(cell.paper, source.and_then(|c| c.paper), "{cell:?}");
        }
        assert_eq!(
            official_evaluations("halfcheetah-like-medium-expert-v0"),
            10
        );
        assert_eq!(protocol.parts.len(), 2);
    }

    #[test]
    fn the_stitch_data_table_judges_both_kinds_of_data_on_the_stitching_tasks() {
        let t = table("stitch-data").unwrap();
        assert_eq!(t.rows.len(), 6);
        assert_eq!(t.columns, ["CQL", "DT", "QDT", "QT", "IQL", "TD3+BC"]);
        let d4rl = t.cell("large D4RL-style", "QT").unwrap();
        assert_eq!(d4rl.dataset, "maze2d-large-v1");
        assert_eq!(d4rl.args, plain(&["--eval-env", "maze2d-large-stitch-v0"]));
        let stitch = t.cell("large stitch", "QT").unwrap();
        assert_eq!(stitch.dataset, "maze2d-large-stitch-v0");
        assert!(stitch.args.is_empty());
        assert!(t.cells.iter().all(|c| c.paper.is_none()));
    }
}
