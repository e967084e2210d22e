//! Learning curves of `train` runs: the evaluation's normalised score against the training
//! step, mean ± standard error over seeds, one picture per dataset (e.g. QT against DT on the
//! tuning seeds that chose the quick preset).

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

use qtbench_agent::eval::mean_stderr;

/// One `train` run's evaluation curve, read from its `result.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct RunCurve {
    pub dataset: String,
    /// The run's directory name less the dataset prefix and the `-s<seed>` suffix
    /// (`maze2d-medium-v1-qt-critic256-s100` → `qt-critic256`), so seeds of a variant group.
    pub label: String,
    pub seed: u64,
    /// (step, mean normalised score of that evaluation).
    pub points: Vec<(usize, f64)>,
}

/// A variant's curve over its seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    pub dataset: String,
    pub label: String,
    pub seeds: Vec<u64>,
    pub points: Vec<CurvePoint>,
}

/// One step of a [`Curve`]: mean and standard error over the `seeds` runs evaluated there.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePoint {
    pub step: usize,
    pub mean: f64,
    pub stderr: f64,
    pub seeds: usize,
}

/// Every run directory under `dir` holding a `result.json` (`train --out`), sorted by name.
pub fn read_runs(dir: &Path) -> Result<Vec<RunCurve>, String> {
    let entries = fs::read_dir(dir).map_err(|e| format!("reading {}: {e}", dir.display()))?;
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("result.json").is_file())
        .filter_map(|e| e.file_name().into_string().ok())
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(format!(
            "no run under {} (a run is a directory with the result.json `train --out` writes)",
            dir.display()
        ));
    }
    names
        .iter()
        .map(|name| {
            let path = dir.join(name).join("result.json");
            let text = fs::read_to_string(&path)
                .map_err(|e| format!("reading {}: {e}", path.display()))?;
            parse_run(name, &text).map_err(|e| format!("{}: {e}", path.display()))
        })
        .collect()
}

/// A run from its directory name and its `result.json`.
pub fn parse_run(name: &str, result_json: &str) -> Result<RunCurve, String> {
    let value: serde_json::Value =
        serde_json::from_str(result_json).map_err(|e| format!("not JSON: {e}"))?;
    let summary = &value["summary"];
    let dataset = summary["dataset"]
        .as_str()
        .ok_or("no summary.dataset")?
        .to_string();
    let seed = summary["seed"].as_u64().ok_or("no summary.seed")?;
    let evaluations = summary["evaluations"]
        .as_array()
        .ok_or("no summary.evaluations")?;
    let points = evaluations
        .iter()
        .map(|e| {
            let step = e[0].as_u64().ok_or("an evaluation without a step")? as usize;
            let score = e[1]["mean_normalized"]
                .as_f64()
                .ok_or("an evaluation without mean_normalized")?;
            Ok((step, score))
        })
        .collect::<Result<Vec<_>, &str>>()?;
    let without_seed = name
        .strip_suffix(&format!("-s{seed}"))
        .unwrap_or(name)
        .to_string();
    let label = without_seed
        .strip_prefix(&format!("{dataset}-"))
        .map(str::to_string)
        .unwrap_or(without_seed);
    Ok(RunCurve {
        dataset,
        label,
        seed,
        points,
    })
}

/// Runs grouped by (dataset, label); at each step, the mean and standard error over the
/// runs evaluated there (a step some seeds lack shows its smaller count).
pub fn aggregate(runs: &[RunCurve]) -> Vec<Curve> {
    let mut groups: BTreeMap<(String, String), Vec<&RunCurve>> = BTreeMap::new();
    for run in runs {
        groups
            .entry((run.dataset.clone(), run.label.clone()))
            .or_default()
            .push(run);
    }
    groups
        .into_iter()
        .map(|((dataset, label), members)| {
            let mut by_step: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
            for run in &members {
                for &(step, score) in &run.points {
                    by_step.entry(step).or_default().push(score);
                }
            }
            let mut seeds: Vec<u64> = members.iter().map(|r| r.seed).collect();
            seeds.sort_unstable();
            Curve {
                dataset,
                label,
                seeds,
                points: by_step
                    .into_iter()
                    .map(|(step, scores)| {
                        let (mean, stderr) = mean_stderr(&scores);
                        CurvePoint {
                            step,
                            mean,
                            stderr,
                            seeds: scores.len(),
                        }
                    })
                    .collect(),
            }
        })
        .collect()
}

/// The datasets of `curves` (as [`aggregate`] orders them, by dataset), each once.
pub fn datasets(curves: &[Curve]) -> Vec<&str> {
    let mut datasets: Vec<&str> = curves.iter().map(|c| c.dataset.as_str()).collect();
    datasets.dedup();
    datasets
}

/// A Markdown table per dataset: one line per curve, mean ± s.e. at each evaluated step.
pub fn markdown(curves: &[Curve]) -> String {
    let mut out = String::from(
        "# Learning curves\n\nNormalised score of each evaluation, mean ± standard error over the seeds listed (a cell with fewer seeds says how many; one seed has no error).\n",
    );
    for dataset in datasets(curves) {
        let mine: Vec<&Curve> = curves.iter().filter(|c| c.dataset == dataset).collect();
        let mut steps: Vec<usize> = mine
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.step))
            .collect();
        steps.sort_unstable();
        steps.dedup();
        out.push_str(&format!("\n## {dataset}\n\n| run | seeds |"));
        for step in &steps {
            out.push_str(&format!(" {step} |"));
        }
        out.push_str("\n|---|---|");
        out.push_str(&"---|".repeat(steps.len()));
        for curve in mine {
            let seeds: Vec<String> = curve.seeds.iter().map(u64::to_string).collect();
            out.push_str(&format!("\n| {} | {} |", curve.label, seeds.join(", ")));
            for step in &steps {
                match curve.points.iter().find(|p| p.step == *step) {
                    Some(p) if p.seeds == 1 => out.push_str(&format!(" {:.1} |", p.mean)),
                    Some(p) if p.seeds < curve.seeds.len() => out.push_str(&format!(
                        " {:.1} ± {:.1} ({} seeds) |",
                        p.mean, p.stderr, p.seeds
                    )),
                    Some(p) => out.push_str(&format!(" {:.1} ± {:.1} |", p.mean, p.stderr)),
                    None => out.push_str(" – |"),
                }
            }
        }
        out.push('\n');
    }
    out
}

/// The picture of one dataset's curves: a line per curve through its means, with a
/// standard-error bar at each step.
pub fn svg(dataset: &str, curves: &[&Curve]) -> Result<String, String> {
    use plotters::prelude::*;

    let points = || curves.iter().flat_map(|c| c.points.iter());
    let first = points().map(|p| p.step).min().unwrap_or(0) as f64;
    let last = (points().map(|p| p.step).max().unwrap_or(1) as f64).max(first + 1.0);
    let top = points()
        .map(|p| p.mean + p.stderr)
        .fold(f64::NEG_INFINITY, f64::max)
        .max(1.0);
    let bottom = points()
        .map(|p| p.mean - p.stderr)
        .fold(f64::INFINITY, f64::min)
        .min(0.0);
    let pad = 0.05 * (top - bottom);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (720, 440)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("{dataset} — evaluation, mean ± s.e. over seeds"),
                ("sans-serif", 16),
            )
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..last * 1.02, bottom - pad..top + pad)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("training step")
            .y_desc("normalised score")
            .draw()
            .map_err(|e| e.to_string())?;
        let spread = last * 0.004;
        for (i, curve) in curves.iter().enumerate() {
            let colour = Palette99::pick(i).to_rgba();
            // Side by side by a hair, so equal steps' error bars stay apart.
            let offset = (i as f64 - (curves.len() as f64 - 1.0) / 2.0) * spread;
            let line: Vec<(f64, f64)> = curve
                .points
                .iter()
                .map(|p| (p.step as f64 + offset, p.mean))
                .collect();
            chart
                .draw_series(std::iter::once(PathElement::new(
                    line.clone(),
                    colour.stroke_width(2),
                )))
                .map_err(|e| e.to_string())?
                .label(format!("{} (seeds {})", curve.label, curve.seeds.len()))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2))
                });
            for p in &curve.points {
                let x = p.step as f64 + offset;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(x, p.mean - p.stderr), (x, p.mean + p.stderr)],
                        colour.stroke_width(1),
                    )))
                    .map_err(|e| e.to_string())?;
            }
            chart
                .draw_series(
                    line.into_iter()
                        .map(|xy| Circle::new(xy, 3, colour.filled())),
                )
                .map_err(|e| e.to_string())?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// Two variants compared on the runs they share: for each (dataset, seed) both ran to the same
/// last step, the challenger's last evaluation minus the base's, pooled per group of datasets
/// (the mazes, the bodies). Pairing by seed removes the seed's own luck from the difference,
/// which is what a tuning rule ("adopt only if the mean difference is above twice its s.e.")
/// needs.
#[derive(Debug, Clone, PartialEq)]
pub struct PairedComparison {
    pub base: String,
    pub challenger: String,
    /// Per group, then per dataset: (name, differences).
    pub groups: Vec<(String, Vec<f64>)>,
    pub datasets: Vec<(String, Vec<f64>)>,
    /// (dataset, seed) runs of either variant without a partner at the same last step.
    pub unpaired: Vec<(String, u64)>,
}

/// The group a dataset pools into for a [`PairedComparison`].
pub fn group_of(dataset: &str) -> &'static str {
    if crate::ablate::presets::Preset::is_maze(dataset) {
        "mazes"
    } else {
        "bodies"
    }
}

/// Pairs `challenger` with `base` (run labels, e.g. `cql-d3rlpy` and `cql-corl`).
pub fn paired(runs: &[RunCurve], base: &str, challenger: &str) -> Result<PairedComparison, String> {
    let last = |run: &RunCurve| run.points.iter().max_by_key(|p| p.0).copied();
    let of = |label: &str| -> BTreeMap<(String, u64), (usize, f64)> {
        runs.iter()
            .filter(|r| r.label == label)
            .filter_map(|r| last(r).map(|l| ((r.dataset.clone(), r.seed), l)))
            .collect()
    };
    let (bases, challengers) = (of(base), of(challenger));
    for (label, found) in [(base, &bases), (challenger, &challengers)] {
        if found.is_empty() {
            let mut labels: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
            labels.sort_unstable();
            labels.dedup();
            return Err(format!(
                "no run labelled `{label}` (the labels here: {})",
                labels.join(", ")
            ));
        }
    }
    let mut groups: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut datasets: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut unpaired = Vec::new();
    for (key, (step, score)) in &challengers {
        match bases.get(key) {
            Some((base_step, base_score)) if base_step == step => {
                let difference = score - base_score;
                groups
                    .entry(group_of(&key.0).to_string())
                    .or_default()
                    .push(difference);
                datasets.entry(key.0.clone()).or_default().push(difference);
            }
            _ => unpaired.push(key.clone()),
        }
    }
    unpaired.extend(
        bases
            .keys()
            .filter(|k| !challengers.contains_key(*k))
            .cloned(),
    );
    unpaired.sort();
    Ok(PairedComparison {
        base: base.to_string(),
        challenger: challenger.to_string(),
        groups: groups.into_iter().collect(),
        datasets: datasets.into_iter().collect(),
        unpaired,
    })
}

impl PairedComparison {
    /// A Markdown section: per group and per dataset, the pairs, the mean difference ± s.e.
    /// and whether it clears twice its standard error.
    pub fn markdown(&self) -> String {
        let mut out = format!(
            "\n## Paired: {} − {} (last evaluation)\n\nFor each (dataset, seed) both ran to the same last step, the difference of the last evaluation's normalised score; mean ± standard error over the pairs. \"> 2 s.e.\" says whether the mean is above twice its standard error (with at least two pairs).\n\n| datasets | pairs | difference | > 2 s.e. |\n|---|---|---|---|",
            self.challenger, self.base
        );
        let rows = self.groups.iter().map(|(g, d)| (format!("**{g}**"), d));
        let rows = rows.chain(self.datasets.iter().map(|(n, d)| (n.clone(), d)));
        for (name, differences) in rows {
            let (mean, stderr) = mean_stderr(differences);
            let clears = differences.len() >= 2 && mean > 2.0 * stderr;
            out.push_str(&format!(
                "\n| {name} | {} | {mean:+.2} ± {stderr:.2} | {} |",
                differences.len(),
                if clears { "yes" } else { "no" }
            ));
        }
        out.push('\n');
        if !self.unpaired.is_empty() {
            let list: Vec<String> = self
                .unpaired
                .iter()
                .map(|(d, s)| format!("{d} s{s}"))
                .collect();
            out.push_str(&format!(
                "\nWithout a partner at the same last step (left out): {}.\n",
                list.join(", ")
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(dataset: &str, seed: u64, points: &[(usize, f64)]) -> String {
        let evaluations: Vec<serde_json::Value> = points
            .iter()
            .map(|(s, v)| serde_json::json!([s, {"mean_normalized": v}]))
            .collect();
        serde_json::json!({"summary": {"dataset": dataset, "seed": seed, "evaluations": evaluations}})
            .to_string()
    }

    #[test]
    fn runs_group_by_variant_and_average_by_hand() {
        let d = "maze2d-medium-v1";
        let runs = vec![
            parse_run(
                "maze2d-medium-v1-qt-s100",
                &result(d, 100, &[(1000, 10.0), (2000, 30.0)]),
            )
            .unwrap(),
            parse_run(
                "maze2d-medium-v1-qt-s101",
                &result(d, 101, &[(1000, 20.0), (2000, 50.0)]),
            )
            .unwrap(),
            parse_run("maze2d-medium-v1-qt-s102", &result(d, 102, &[(1000, 60.0)])).unwrap(),
            parse_run(
                "maze2d-medium-v1-qt-critic256-s100",
                &result(d, 100, &[(1000, 5.0)]),
            )
            .unwrap(),
        ];
        assert_eq!(runs[3].label, "qt-critic256");
        let curves = aggregate(&runs);
        assert_eq!(curves.len(), 2);
        let qt = curves.iter().find(|c| c.label == "qt").unwrap();
        assert_eq!(qt.seeds, vec![100, 101, 102]);
        // Step 1000: 10, 20, 60 → mean 30, sample variance (400 + 100 + 900)/2 = 700, s.e. √(700/3).
        assert_eq!(qt.points[0].step, 1000);
        assert!((qt.points[0].mean - 30.0).abs() < 1e-12);
        assert!((qt.points[0].stderr - (700.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(qt.points[0].seeds, 3);
        // Step 2000: only two seeds got there: 30, 50 → 40 ± 10.
        assert!((qt.points[1].mean - 40.0).abs() < 1e-12);
        assert!((qt.points[1].stderr - 10.0).abs() < 1e-12);
        assert_eq!(qt.points[1].seeds, 2);
        let table = markdown(&curves);
        assert!(table.contains("| qt | 100, 101, 102 | 30.0 ± 15.3 | 40.0 ± 10.0 (2 seeds) |"));
        assert!(
            table.contains("| qt-critic256 | 100 | 5.0 | – |"),
            "one seed: no error"
        );
        let picture = svg(d, &curves.iter().collect::<Vec<_>>()).unwrap();
        assert!(picture.starts_with("<svg") && picture.contains("qt-critic256"));
    }

    #[test]
    fn a_result_without_evaluations_is_refused_with_its_reason() {
        let err = parse_run("x-s1", r#"{"summary": {"dataset": "x", "seed": 1}}"#).unwrap_err();
        assert!(err.contains("evaluations"), "{err}");
        assert!(parse_run("x-s1", "not json")
            .unwrap_err()
            .contains("not JSON"));
    }

    #[test]
    fn paired_differences_pool_by_group_and_leave_out_the_unpaired() {
        let run = |name: &str, d: &str, seed, last: f64| {
            parse_run(name, &result(d, seed, &[(5, -100.0), (10, last)])).unwrap()
        };
        let (m, u, h) = (
            "maze2d-medium-v1",
            "maze2d-umaze-v1",
            "hopper-like-medium-replay-v0",
        );
        let runs = vec![
            run("maze2d-medium-v1-cql-corl-s100", m, 100, 10.0),
            run("maze2d-medium-v1-cql-d3rlpy-s100", m, 100, 14.0),
            run("maze2d-medium-v1-cql-corl-s101", m, 101, 20.0),
            run("maze2d-medium-v1-cql-d3rlpy-s101", m, 101, 22.0),
            run("maze2d-umaze-v1-cql-corl-s100", u, 100, 0.0),
            run("maze2d-umaze-v1-cql-d3rlpy-s100", u, 100, 6.0),
            // Stopped early: its last step (5) is not its partner's (10).
            parse_run(
                "maze2d-umaze-v1-cql-corl-s101",
                &result(u, 101, &[(5, 0.0)]),
            )
            .unwrap(),
            run("maze2d-umaze-v1-cql-d3rlpy-s101", u, 101, 50.0),
            run("hopper-like-medium-replay-v0-cql-corl-s100", h, 100, 30.0),
            run("hopper-like-medium-replay-v0-cql-d3rlpy-s100", h, 100, 25.0),
            run("hopper-like-medium-replay-v0-cql-d3rlpy-s102", h, 102, 25.0),
        ];
        let cmp = paired(&runs, "cql-corl", "cql-d3rlpy").unwrap();
        // Mazes: 4, 2, 6 → mean 4, variance (0 + 4 + 4)/2 = 4, s.e. √(4/3) = 1.155; 4 > 2.31.
        let (name, mazes) = &cmp.groups[1];
        assert_eq!(name, "mazes");
        assert_eq!(mazes, &vec![4.0, 2.0, 6.0]);
        assert_eq!(cmp.groups[0], ("bodies".to_string(), vec![-5.0]));
        assert_eq!(
            cmp.unpaired,
            vec![(h.to_string(), 102), (u.to_string(), 101)]
        );
        let table = cmp.markdown();
        assert!(
            table.contains("| **mazes** | 3 | +4.00 ± 1.15 | yes |"),
            "{table}"
        );
        assert!(
            table.contains("| **bodies** | 1 | -5.00 ± 0.00 | no |"),
            "one pair never clears: {table}"
        );
        assert!(
            table.contains("| maze2d-medium-v1 | 2 | +3.00 ± 1.00 | yes |"),
            "{table}"
        );
        assert!(table.contains("maze2d-umaze-v1 s101"), "{table}");
        let err = paired(&runs, "cql-corl", "cql-lr").unwrap_err();
        assert!(
            err.contains("cql-lr") && err.contains("cql-d3rlpy"),
            "{err}"
        );
    }
}
