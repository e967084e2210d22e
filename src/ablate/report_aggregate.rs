//! A table's aggregate statistics in its report: per arm, the interquartile mean of the
//! normalised scores with its stratified bootstrap interval, QT's probability of improvement
//! over each other arm, and the performance profiles; as a Markdown section, a CSV and a
//! picture.

use crate::ablate::aggregate::{
    aggregate_iqm, bootstrap_interval, improvement_interval, performance_profile,
    probability_of_improvement, BOOTSTRAP_SEED, CONFIDENCE, RESAMPLES,
};
use crate::ablate::presets::Preset;
use crate::ablate::report::RunRecord;
use crate::ablate::tables::{ArmAxis, Table};

/// Which evaluation a statistic is of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Evaluation {
    /// The last evaluation of each run (qtbench's number).
    Last,
    /// The best evaluation of each run (selected on evaluation returns).
    Best,
    /// The best of each run's official-schedule evaluations (the paper's statistic).
    PaperBest,
}

/// One arm's scores, per stratum, and what is computed from them.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmAggregate {
    pub arm: String,
    /// Runs with a record, over every stratum.
    pub runs: usize,
    pub iqm_last: f64,
    pub iqm_last_interval: Option<(f64, f64)>,
    pub iqm_best: f64,
    pub iqm_best_interval: Option<(f64, f64)>,
    /// P(QT > this arm) on the last evaluation, with its interval; `None` for QT itself or
    /// where the table has no QT arm.
    pub qt_better: Option<(f64, Option<(f64, f64)>)>,
    /// The IQM of the paper-style best with its interval, when every run of the arm has one.
    pub iqm_paper_best: Option<(f64, Option<(f64, f64)>)>,
    /// P(QT > this arm) on the paper-style best, where both arms have it for every run.
    pub qt_better_paper_best: Option<(f64, Option<(f64, f64)>)>,
}

/// The arms and strata of `table`: (arm label, stratum labels) per its axis.
fn axes(table: &Table) -> (&[String], &[String]) {
    match table.arms {
        ArmAxis::Columns => (&table.columns, &table.rows),
        ArmAxis::Rows => (&table.rows, &table.columns),
    }
}

/// The arm that is QT: labelled "QT", or ending in "(QT)" (the components table's full QT).
pub fn qt_arm(table: &Table) -> Option<&str> {
    axes(table)
        .0
        .iter()
        .find(|a| *a == "QT" || a.ends_with("(QT)"))
        .map(String::as_str)
}

/// `arm`'s scores at `evaluation`, one list per stratum that has runs.
fn strata(
    table: &Table,
    records: &[RunRecord],
    arm: &str,
    evaluation: Evaluation,
) -> Vec<Vec<f64>> {
    let (_, strata) = axes(table);
    strata
        .iter()
        .map(|stratum| {
            let (row, column) = match table.arms {
                ArmAxis::Columns => (stratum.as_str(), arm),
                ArmAxis::Rows => (arm, stratum.as_str()),
            };
            records
                .iter()
                .filter(|r| r.row == row && r.column == column)
                .filter_map(|r| match evaluation {
                    Evaluation::Last => Some(r.last),
                    Evaluation::Best => Some(r.best),
                    Evaluation::PaperBest => r.paper_best(),
                })
                .collect()
        })
        .collect()
}

/// Every arm's aggregate, in the table's order; arms with no run are left out.
pub fn aggregates(table: &Table, records: &[RunRecord]) -> Vec<ArmAggregate> {
    let qt = qt_arm(table);
    let qt_last = qt.map(|arm| strata(table, records, arm, Evaluation::Last));
    // The paper-style best only where every run of the arm has one.
    let paper_best = |arm: &str| {
        let all = strata(table, records, arm, Evaluation::PaperBest);
        let complete = all
            .iter()
            .map(Vec::len)
            .eq(strata(table, records, arm, Evaluation::Last)
                .iter()
                .map(Vec::len));
        (complete && all.iter().any(|s| !s.is_empty())).then_some(all)
    };
    let qt_paper_best = qt.and_then(paper_best);
    let (arms, _) = axes(table);
    arms.iter()
        .enumerate()
        .filter_map(|(i, arm)| {
            let last = strata(table, records, arm, Evaluation::Last);
            let runs: usize = last.iter().map(Vec::len).sum();
            if runs == 0 {
                return None;
            }
            let present = |s: Vec<Vec<f64>>| -> Vec<Vec<f64>> {
                s.into_iter().filter(|runs| !runs.is_empty()).collect()
            };
            let best = present(strata(table, records, arm, Evaluation::Best));
            let seed = BOOTSTRAP_SEED.wrapping_add(i as u64);
            let qt_better = match (&qt_last, qt) {
                (Some(qt_runs), Some(qt)) if qt != arm => Some((
                    probability_of_improvement(qt_runs, &last),
                    improvement_interval(qt_runs, &last, RESAMPLES, CONFIDENCE, seed ^ 0xB0),
                )),
                _ => None,
            };
            let paper = paper_best(arm);
            let qt_better_paper_best = match (&qt_paper_best, &paper, qt) {
                (Some(qt_runs), Some(runs), Some(qt)) if qt != arm => Some((
                    probability_of_improvement(qt_runs, runs),
                    improvement_interval(qt_runs, runs, RESAMPLES, CONFIDENCE, seed ^ 0xB1),
                )),
                _ => None,
            };
            let iqm_paper_best = paper.map(present).map(|runs| {
                (
                    aggregate_iqm(&runs),
                    bootstrap_interval(&runs, aggregate_iqm, RESAMPLES, CONFIDENCE, seed ^ 0x9A),
                )
            });
            let last = present(last);
            Some(ArmAggregate {
                arm: arm.clone(),
                runs,
                iqm_last: aggregate_iqm(&last),
                iqm_last_interval: bootstrap_interval(
                    &last,
                    aggregate_iqm,
                    RESAMPLES,
                    CONFIDENCE,
                    seed,
                ),
                iqm_best: aggregate_iqm(&best),
                iqm_best_interval: bootstrap_interval(
                    &best,
                    aggregate_iqm,
                    RESAMPLES,
                    CONFIDENCE,
                    seed ^ 0xBE57,
                ),
                qt_better,
                iqm_paper_best,
                qt_better_paper_best,
            })
        })
        .collect()
}

fn with_interval(value: f64, interval: Option<(f64, f64)>, digits: usize) -> String {
    match interval {
        Some((low, high)) => format!("{value:.digits$} [{low:.digits$}, {high:.digits$}]"),
        None => format!("{value:.digits$}"),
    }
}

/// The report's aggregate section: a line per statistic, a column per arm.
pub fn markdown(table: &Table, records: &[RunRecord]) -> String {
    let all = aggregates(table, records);
    if all.is_empty() {
        return String::new();
    }
    let (_, strata) = axes(table);
    let strata_name = match table.arms {
        ArmAxis::Columns => "rows",
        ArmAxis::Rows => "columns",
    };
    let mut out = format!(
        "\n### Aggregate over the {} {}\n\nInterquartile mean (IQM) of the normalised \
         scores of every run, with its {:.0} % stratified bootstrap interval ({strata_name} as \
         strata, seeds resampled within each, {RESAMPLES} resamples, seeded), as rliable computes \
         them; a {} with no run is left out.",
        strata.len(),
        if strata.len() == 1 {
            &strata_name[..strata_name.len() - 1]
        } else {
            strata_name
        },
        100.0 * CONFIDENCE,
        &strata_name[..strata_name.len() - 1],
    );
    if let Some(qt) = qt_arm(table) {
        let named = if qt == "QT" {
            String::new()
        } else {
            format!(" (QT: {qt})")
        };
        out.push_str(&format!(
            " P(QT > X): the probability that a run of QT{named} scores above a run of X on the \
             same {}, last evaluation, with its interval (0.5: neither is ahead).",
            &strata_name[..strata_name.len() - 1]
        ));
    }
    out.push_str("\n\n");
    let labels: Vec<&str> = all.iter().map(|a| a.arm.as_str()).collect();
    out.push_str(&format!("| | {} |\n", labels.join(" | ")));
    out.push_str(&format!("|---|{}\n", "---|".repeat(all.len())));
    let line = |name: &str, cell: &dyn Fn(&ArmAggregate) -> String| {
        let cells: Vec<String> = all.iter().map(cell).collect();
        format!("| {name} | {} |\n", cells.join(" | "))
    };
    out.push_str(&line("runs", &|a| a.runs.to_string()));
    out.push_str(&line("IQM, **last**", &|a| {
        with_interval(a.iqm_last, a.iqm_last_interval, 1)
    }));
    out.push_str(&line("IQM, best", &|a| {
        with_interval(a.iqm_best, a.iqm_best_interval, 1)
    }));
    let paper_style = all.iter().any(|a| a.iqm_paper_best.is_some());
    let pair = |value: Option<(f64, Option<(f64, f64)>)>, digits: usize| match value {
        Some((v, interval)) => with_interval(v, interval, digits),
        None => "–".into(),
    };
    if paper_style {
        out.push_str(&line("IQM, *paper-style best*", &|a| {
            pair(a.iqm_paper_best, 1)
        }));
    }
    if qt_arm(table).is_some() {
        out.push_str(&line("P(QT > X), last", &|a| pair(a.qt_better, 2)));
        if paper_style {
            out.push_str(&line("P(QT > X), *paper-style best*", &|a| {
                pair(a.qt_better_paper_best, 2)
            }));
        }
    }
    out
}

/// The aggregate CSV: one line per arm, quoted by the `csv` crate.
pub fn csv(table: &Table, preset: &Preset, records: &[RunRecord]) -> String {
    let mut out = csv::Writer::from_writer(Vec::new());
    out.write_record([
        "table",
        "preset",
        "arm",
        "runs",
        "iqm_last",
        "iqm_last_low",
        "iqm_last_high",
        "iqm_best",
        "iqm_best_low",
        "iqm_best_high",
        "p_qt_better_last",
        "p_qt_better_low",
        "p_qt_better_high",
        "iqm_paper_style_best",
        "iqm_paper_style_best_low",
        "iqm_paper_style_best_high",
        "p_qt_better_paper_style_best",
        "p_qt_better_paper_style_best_low",
        "p_qt_better_paper_style_best_high",
    ])
    .expect("writing to memory");
    let bounds = |interval: Option<(f64, f64)>| {
        interval.map_or((String::new(), String::new()), |(l, h)| {
            (l.to_string(), h.to_string())
        })
    };
    for a in aggregates(table, records) {
        let (last_low, last_high) = bounds(a.iqm_last_interval);
        let (best_low, best_high) = bounds(a.iqm_best_interval);
        let with_bounds = |value: Option<(f64, Option<(f64, f64)>)>| match value {
            Some((v, interval)) => (v.to_string(), bounds(interval)),
            None => (String::new(), (String::new(), String::new())),
        };
        let (p, (p_low, p_high)) = with_bounds(a.qt_better);
        let (paper_iqm, (paper_low, paper_high)) = with_bounds(a.iqm_paper_best);
        let (paper_p, (paper_p_low, paper_p_high)) = with_bounds(a.qt_better_paper_best);
        out.write_record([
            table.name,
            &preset.name,
            &a.arm,
            &a.runs.to_string(),
            &a.iqm_last.to_string(),
            &last_low,
            &last_high,
            &a.iqm_best.to_string(),
            &best_low,
            &best_high,
            &p,
            &p_low,
            &p_high,
            &paper_iqm,
            &paper_low,
            &paper_high,
            &paper_p,
            &paper_p_low,
            &paper_p_high,
        ])
        .expect("writing to memory");
    }
    String::from_utf8(out.into_inner().expect("writing to memory")).expect("UTF-8 fields")
}

/// The performance profiles: for each arm, the fraction of its runs whose last normalised
/// score is above τ, against τ.
pub fn profile_svg(
    table: &Table,
    preset: &Preset,
    records: &[RunRecord],
) -> Result<String, String> {
    use plotters::prelude::*;

    let (arms, _) = axes(table);
    let scores: Vec<(&String, Vec<f64>)> = arms
        .iter()
        .map(|arm| {
            let runs = strata(table, records, arm, Evaluation::Last);
            (arm, runs.into_iter().flatten().collect::<Vec<f64>>())
        })
        .filter(|(_, s)| !s.is_empty())
        .collect();
    let all = scores.iter().flat_map(|(_, s)| s.iter().copied());
    let (low, high) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), s| {
        (l.min(s), h.max(s))
    });
    let (low, high) = if low.is_finite() {
        (low.min(0.0) - 1.0, high.max(low + 1.0) + 1.0)
    } else {
        (0.0, 100.0)
    };
    let thresholds: Vec<f64> = (0..=200)
        .map(|i| low + (high - low) * i as f64 / 200.0)
        .collect();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "{} — preset {}: performance profiles",
                    table.title, preset.name
                ),
                ("sans-serif", 15),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(48)
            .build_cartesian_2d(low..high, 0.0..1.02)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("normalised score τ (last evaluation)")
            .y_desc("fraction of runs with score > τ")
            .draw()
            .map_err(|e| e.to_string())?;
        for (i, (arm, runs)) in scores.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let profile = performance_profile(runs, &thresholds);
            chart
                .draw_series(std::iter::once(PathElement::new(
                    thresholds.iter().copied().zip(profile).collect::<Vec<_>>(),
                    color.stroke_width(2),
                )))
                .map_err(|e| e.to_string())?
                .label(format!("{arm} ({} runs)", runs.len()))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ablate::presets::preset;
    use crate::ablate::report::record_of;
    use crate::ablate::tables::table;

    fn records(scores: &[(&str, &str, u64, f64)]) -> Vec<RunRecord> {
        let t = table("stitching").unwrap();
        let p = preset("smoke").unwrap();
        scores
            .iter()
            .map(|&(row, column, seed, last)| {
                let mut r = record_of(&t, row, column, seed, &p);
                r.last = last;
                r.best = last + 1.0;
                r
            })
            .collect()
    }

    #[test]
    fn arms_are_the_columns_with_the_rows_as_strata_and_qt_compared_with_each() {
        let t = table("stitching").unwrap();
        let r = records(&[
            ("umaze", "QT", 0, 30.0),
            ("umaze", "QT", 1, 50.0),
            ("medium", "QT", 0, 10.0),
            ("umaze", "DT", 0, 20.0),
            ("umaze", "DT", 1, 40.0),
            ("medium", "DT", 0, 10.0),
        ]);
        let all = aggregates(&t, &r);
        assert_eq!(
            all.iter().map(|a| a.arm.as_str()).collect::<Vec<_>>(),
            ["DT", "QT"]
        );
        let (dt, qt) = (&all[0], &all[1]);
        assert_eq!((dt.runs, qt.runs), (3, 3));
        // Three runs: nothing trimmed, the plain mean.
        assert_eq!(qt.iqm_last, 30.0);
        assert_eq!(qt.iqm_best, 31.0);
        assert_eq!(qt.qt_better, None);
        // umaze: QT 30, 50 against DT 20, 40 → 3 of 4 pairs; medium: a tie → 0.5.
        let (p, interval) = dt.qt_better.unwrap();
        assert_eq!(p, (0.75 + 0.5) / 2.0);
        let (low, high) = interval.unwrap();
        assert!(low <= p && p <= high);
        let md = markdown(&t, &r);
        assert!(md.contains("| | DT | QT |"), "{md}");
        assert!(md.contains("| IQM, **last** | 23.3 ["), "{md}");
        assert!(md.contains("| P(QT > X), last | 0.6"), "{md}");
        let csv_text = csv(&t, &preset("smoke").unwrap(), &r);
        let mut reader = csv::Reader::from_reader(csv_text.as_bytes());
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 2);
        assert_eq!(&rows[1][2], "QT");
        assert_eq!(&rows[0][10], "0.625");
        let picture = profile_svg(&t, &preset("smoke").unwrap(), &r).unwrap();
        assert!(picture.contains("QT (3 runs)") && picture.contains("DT (3 runs)"));
    }

    #[test]
    fn the_paper_style_best_is_aggregated_only_where_every_run_has_it() {
        let t = table("stitching").unwrap();
        let mut r = records(&[
            ("umaze", "QT", 0, 30.0),
            ("umaze", "QT", 1, 50.0),
            ("umaze", "DT", 0, 20.0),
            ("umaze", "DT", 1, 40.0),
        ]);
        let md = markdown(&t, &r);
        assert!(!md.contains("paper-style"), "{md}");
        // Paper-style bests: QT 90, 70; DT 60, 100 → QT above in 2 of 4 pairs.
        for (record, best) in r.iter_mut().zip([90.0, 70.0, 60.0, 100.0]) {
            record.train_result = serde_json::json!({"summary": {"paper_evaluations": [
                [1, {"mean_normalized": best}]
            ]}});
        }
        let all = aggregates(&t, &r);
        assert_eq!(all[1].iqm_paper_best.unwrap().0, 80.0);
        assert_eq!(all[0].qt_better_paper_best.unwrap().0, 0.5);
        assert_eq!(all[0].qt_better.unwrap().0, 0.75);
        let md = markdown(&t, &r);
        assert!(md.contains("| IQM, *paper-style best* | 80.0 ["), "{md}");
        assert!(
            md.contains("| P(QT > X), *paper-style best* | 0.50 ["),
            "{md}"
        );
        // One DT run without the schedule: DT has no paper-style aggregate, nor QT over DT.
        r[3].train_result = serde_json::Value::Null;
        let all = aggregates(&t, &r);
        assert_eq!(all[0].iqm_paper_best, None);
        assert_eq!(all[0].qt_better_paper_best, None);
        assert!(all[1].iqm_paper_best.is_some());
    }

    #[test]
    fn a_table_of_rows_compares_its_rows_and_finds_qt_by_label() {
        let components = table("components").unwrap();
        assert_eq!(components.arms, ArmAxis::Rows);
        assert!(qt_arm(&components).is_some_and(|a| a.ends_with("(QT)")));
        assert_eq!(qt_arm(&table("horizon").unwrap()), Some("QT"));
        assert_eq!(qt_arm(&table("eta").unwrap()), None);
        assert!(aggregates(&components, &[]).is_empty());
        assert_eq!(markdown(&components, &[]), "");
    }
}
