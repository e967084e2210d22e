//! What the official evaluation schedule changes in a table: each method's gap between its
//! last evaluation and the paper-style best, and the paper's orderings (QT above each other
//! method, row by row) under the paper's numbers, qtbench's last and the paper-style best.

use crate::ablate::report::{cell_stats, CellStats, RunRecord};
use crate::ablate::tables::{ArmAxis, Table};

/// Whether QT's mean is above `other`'s under one statistic, per row: None where a side is
/// missing.
fn above(qt: Option<f64>, other: Option<f64>) -> Option<bool> {
    Some(qt? > other?)
}

fn shown(answer: Option<bool>) -> &'static str {
    match answer {
        Some(true) => "yes",
        Some(false) => "no",
        None => "–",
    }
}

/// The section, empty unless the table compares methods by column, has a QT column and some
/// run was evaluated on the official schedule.
pub fn markdown(table: &Table, records: &[RunRecord]) -> String {
    let has_schedule = records.iter().any(|r| r.paper_best().is_some());
    let has_qt = table.columns.iter().any(|c| c == "QT");
    if !has_schedule || !has_qt || table.arms != ArmAxis::Columns {
        return String::new();
    }
    let stats = |row: &str, column: &str| cell_stats(records, row, column);
    let mut out = String::from(
        "\n### Last against the paper's statistic\n\nPer method, the mean over rows of the \
         paper-style best minus the last evaluation (cell means over seeds), and the largest \
         such gap:\n\n| method | rows | mean gap | largest gap |\n|---|---|---|---|\n",
    );
    for column in &table.columns {
        let gaps: Vec<(&String, f64)> = table
            .rows
            .iter()
            .filter_map(|row| {
                let s = stats(row, column)?;
                Some((row, s.paper_best?.0 - s.last_mean))
            })
            .collect();
        if gaps.is_empty() {
            continue;
        }
        let mean = gaps.iter().map(|g| g.1).sum::<f64>() / gaps.len() as f64;
        let (row, largest) = gaps
            .iter()
            .fold(gaps[0], |a, &b| if b.1 > a.1 { b } else { a });
        out.push_str(&format!(
            "| {column} | {} | {mean:+.1} | {largest:+.1} ({row}) |\n",
            gaps.len()
        ));
    }
    let others: Vec<&String> = table.columns.iter().filter(|c| *c != "QT").collect();
    out.push_str(
        "\nThe paper's ordering, row by row: is QT's mean above the other method's under the \
         paper's numbers, under qtbench's last evaluation, and under the paper-style best?\n\n",
    );
    let headers: Vec<String> = others
        .iter()
        .map(|o| format!("QT > {o}: paper | last | paper-style"))
        .collect();
    out.push_str(&format!("| row | {} |\n", headers.join(" | ")));
    out.push_str(&format!("|---|{}\n", "---|---|---|".repeat(others.len())));
    // Per other method: rows where QT is above it under (paper, last, paper-style), and rows
    // where each could be asked.
    let mut tallies = vec![[(0usize, 0usize); 3]; others.len()];
    for row in &table.rows {
        let qt = stats(row, "QT");
        let mut cells = Vec::new();
        for (o, other) in others.iter().enumerate() {
            let theirs = stats(row, other);
            let paper = |c: &str| table.cell(row, c).and_then(|c| c.paper);
            let last = |s: &Option<CellStats>| s.as_ref().map(|s| s.last_mean);
            let style = |s: &Option<CellStats>| s.as_ref().and_then(|s| s.paper_best.map(|p| p.0));
            let answers = [
                above(paper("QT"), paper(other)),
                above(last(&qt), last(&theirs)),
                above(style(&qt), style(&theirs)),
            ];
            for (tally, answer) in tallies[o].iter_mut().zip(answers) {
                if let Some(yes) = answer {
                    tally.1 += 1;
                    tally.0 += usize::from(yes);
                }
            }
            cells.push(answers.map(shown).join(" | "));
        }
        out.push_str(&format!("| {row} | {} |\n", cells.join(" | ")));
    }
    let totals: Vec<String> = tallies
        .iter()
        .map(|t| {
            t.iter()
                .map(|(yes, of)| format!("{yes} of {of}"))
                .collect::<Vec<_>>()
                .join(" | ")
        })
        .collect();
    out.push_str(&format!(
        "| **rows where QT is above** | {} |\n",
        totals.join(" | ")
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ablate::presets::preset;
    use crate::ablate::report::record_of;
    use crate::ablate::tables::table;

    /// A protocol record whose official schedule scored `paper_style` at its best (and less
    /// before).
    fn record(row: &str, column: &str, seed: u64, last: f64, paper_style: f64) -> RunRecord {
        let t = table("protocol").unwrap();
        let mut r = record_of(&t, row, column, seed, &preset("smoke").unwrap());
        r.last = last;
        r.best = last;
        r.train_result = serde_json::json!({"summary": {"paper_evaluations": [
            [10, {"mean_normalized": paper_style - 5.0}],
            [20, {"mean_normalized": paper_style}],
        ]}});
        r
    }

    #[test]
    fn gaps_and_orderings_under_each_statistic() {
        let t = table("protocol").unwrap();
        let records = [
            // umaze: QT below DT on last, above it on the paper-style best.
            record("umaze", "QT", 0, 10.0, 60.0),
            record("umaze", "DT", 0, 20.0, 40.0),
            // medium: QT above DT on both.
            record("medium", "QT", 0, 30.0, 50.0),
            record("medium", "DT", 0, 5.0, 10.0),
        ];
        assert_eq!(records[0].paper_best(), Some(60.0));
        assert_eq!(records[0].paper_evaluation_count(), 2);
        let md = markdown(&t, &records);
        // QT's gaps 50 and 20: mean 35, largest on umaze.
        assert!(md.contains("| QT | 2 | +35.0 | +50.0 (umaze) |"), "{md}");
        assert!(md.contains("| DT | 2 | +12.5 | +20.0 (umaze) |"), "{md}");
        // The paper has QT above DT on both rows (105.4 > 31.0; 172.0 > 8.2); IQL has no run.
        assert!(
            md.contains("| umaze | yes | no | yes | yes | – | – |"),
            "{md}"
        );
        assert!(
            md.contains("| medium | yes | yes | yes | yes | – | – |"),
            "{md}"
        );
        assert!(
            md.contains("| **rows where QT is above** | 14 of 14 | 1 of 2 | 2 of 2 |"),
            "{md}"
        );
        // Nothing to say without the schedule, or on a table without a QT column.
        let plain: Vec<RunRecord> = records
            .iter()
            .cloned()
            .map(|mut r| {
                r.train_result = serde_json::Value::Null;
                r
            })
            .collect();
        assert_eq!(markdown(&t, &plain), "");
        assert_eq!(markdown(&table("eta").unwrap(), &records), "");
    }
}
