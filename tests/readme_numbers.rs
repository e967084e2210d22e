//! The README's result tables quote the committed reports: every cell of them must be the
//! report's cell (last score, paper number, "≡ DT"-style label, bold) and every aggregate the
//! report's aggregate, so a retrained table cannot leave the README behind.

use std::collections::HashMap;
use std::fs;
use std::path::Path;

/// A Markdown table: its header cells and its rows' cells, in order.
struct MdTable {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
    /// The line the header is on, 1-based, for messages.
    line: usize,
}

fn cells(line: &str) -> Vec<String> {
    let inner = line.trim().trim_start_matches('|').trim_end_matches('|');
    inner.split('|').map(|c| c.trim().to_string()).collect()
}

/// Every table of `text`, with the last `results/<table>/` path mentioned before it.
fn tables(text: &str) -> Vec<(Option<String>, MdTable)> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut last_report: Option<String> = None;
    let mut i = 0;
    while i < lines.len() {
        let line = lines[i];
        if line.starts_with('|') && lines.get(i + 1).is_some_and(|l| l.starts_with("|---")) {
            let mut table = MdTable {
                header: cells(line),
                rows: Vec::new(),
                line: i + 1,
            };
            i += 2;
            while i < lines.len() && lines[i].starts_with('|') {
                table.rows.push(cells(lines[i]));
                i += 1;
            }
            out.push((last_report.clone(), table));
            continue;
        }
        let mut rest = line;
        while let Some(at) = rest.find("results/") {
            let tail = &rest[at + "results/".len()..];
            if let Some(end) = tail.find("/quick/report.md") {
                last_report = Some(tail[..end].to_string());
            }
            rest = tail;
        }
        i += 1;
    }
    out
}

/// A score cell reduced to what the README quotes: "**51.1 ± 1.8** / … (paper 96.3) ‡" and
/// "**51.1 ± 1.8** (96.3)" both give ("51.1 ± 1.8", Some("96.3"), "", true).
#[derive(Debug, PartialEq)]
struct Score {
    last: String,
    paper: Option<String>,
    label: String,
    bold: bool,
}

fn normalise(text: &str) -> String {
    text.replace('−', "-")
}

fn report_score(cell: &str) -> Option<Score> {
    let cell = normalise(cell);
    let bold = cell.starts_with("**");
    let (last, rest) = cell.trim_start_matches("**").split_once(" / ")?;
    let last = last.trim_end_matches("**").to_string();
    let (_, after_paper) = rest.split_once("(paper ")?;
    let (paper, label) = after_paper.split_once(')')?;
    // Code marks and a cell's seed count ("[5 seeds]") are the report's alone: the README
    // names the seeds in each table's caption.
    let mut label: String = label.replace(['‡', '§'], "");
    if let Some(start) = label.find('[') {
        if let Some(len) = label[start..].find(" seeds]") {
            label.replace_range(start..start + len + " seeds]".len(), "");
        }
    }
    Some(Score {
        last,
        paper: (paper != "–").then(|| paper.to_string()),
        label: label.split_whitespace().collect::<Vec<_>>().join(" "),
        bold,
    })
}

fn readme_score(cell: &str) -> Option<Score> {
    let cell = normalise(cell);
    let bold = cell.starts_with("**");
    let body = cell.trim_start_matches("**");
    let (mean, rest) = body.split_once(" ± ")?;
    let se_len = rest
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(rest.len());
    let last = format!("{mean} ± {}", &rest[..se_len]);
    let mut rest = rest[se_len..].trim_start_matches("**").trim();
    let mut paper = None;
    if let Some(inner) = rest.strip_prefix('(') {
        if let Some((p, after)) = inner.split_once(')') {
            if p.parse::<f64>().is_ok() {
                paper = Some(p.to_string());
                rest = after.trim();
            }
        }
    }
    Some(Score {
        last,
        paper,
        label: rest.to_string(),
        bold,
    })
}

fn report(table: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("results")
        .join(table)
        .join("quick/report.md");
    fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The report's per-cell table (the first one) keyed by row then column, labels without " †".
fn report_cells(table: &str) -> HashMap<(String, String), String> {
    let text = report(table);
    let all = tables(&text);
    let (_, main) = all.first().unwrap_or_else(|| panic!("{table}: no table"));
    let columns: Vec<String> = main.header[1..]
        .iter()
        .map(|c| c.trim_end_matches(" †").to_string())
        .collect();
    let mut out = HashMap::new();
    for row in &main.rows {
        for (column, cell) in columns.iter().zip(&row[1..]) {
            out.insert((row[0].clone(), column.clone()), cell.clone());
        }
    }
    out
}

/// The report's aggregate rows ("IQM, **last**", "P(QT > X), last") keyed by row then column.
fn report_aggregates(table: &str) -> HashMap<(String, String), String> {
    let text = report(table);
    let mut out = HashMap::new();
    for (_, t) in tables(&text) {
        if !t.rows.iter().any(|r| r[0] == "IQM, **last**") {
            continue;
        }
        for row in &t.rows {
            for (column, cell) in t.header[1..].iter().zip(&row[1..]) {
                out.insert((row[0].clone(), column.clone()), normalise(cell));
            }
        }
    }
    out
}

fn readme() -> String {
    fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).expect("README.md")
}

/// The README's table whose first header cell is `first`.
fn readme_table(first: &str) -> MdTable {
    tables(&readme())
        .into_iter()
        .map(|(_, t)| t)
        .find(|t| t.header[0] == first)
        .unwrap_or_else(|| panic!("README: no table headed {first:?}"))
}

const SCORE_TABLES: &[&str] = &["main", "stitching", "sparse-reward", "stitch-data"];

#[test]
fn readme_score_tables_quote_their_reports() {
    let readme = readme();
    let mut checked = HashMap::new();
    let mut wrong = Vec::new();
    for (source, table) in tables(&readme) {
        let Some(source) = source.filter(|s| SCORE_TABLES.contains(&s.as_str())) else {
            continue;
        };
        // Tables with a second label column ("reward", "data") carry the first one down.
        let label_columns = if matches!(table.header[1].as_str(), "reward" | "data") {
            2
        } else {
            1
        };
        if table.header.len() <= label_columns
            || readme_score(&table.rows[0][label_columns]).is_none()
        {
            continue;
        }
        let reported = report_cells(&source);
        let mut first_label = String::new();
        for row in &table.rows {
            if !row[0].is_empty() {
                first_label = row[0].clone();
            }
            let row_label = if label_columns == 2 {
                format!("{first_label} {}", row[1])
            } else {
                first_label.clone()
            };
            for (column, cell) in table.header[label_columns..]
                .iter()
                .zip(&row[label_columns..])
            {
                let column = column.trim_end_matches(" †").to_string();
                let ours = readme_score(cell);
                let theirs = reported
                    .get(&(row_label.clone(), column.clone()))
                    .and_then(|c| report_score(c));
                *checked.entry(source.clone()).or_insert(0) += 1;
                if ours.is_none() || ours != theirs {
                    wrong.push(format!(
                        "README line {} ({source}) {row_label} / {column}: README {cell:?} \
                         = {ours:?}, report {theirs:?}",
                        table.line
                    ));
                }
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    for table in SCORE_TABLES {
        assert!(
            checked.get(*table).copied().unwrap_or(0) >= 30,
            "README's {table} table not found or too small: {checked:?}"
        );
    }
}

#[test]
fn readme_aggregates_quote_their_reports() {
    let table = readme_table("table (rows × seeds)");
    let sources = [
        ("Table 1", "main"),
        ("Stitching", "stitching"),
        ("Table 5", "sparse-reward"),
    ];
    // The report of the last IQM row and its aggregates, read once for its P(QT > X) row too.
    let mut current = None;
    let mut checked = 0;
    let mut wrong = Vec::new();
    for row in &table.rows {
        let report_row = if row[0].ends_with(": IQM") {
            current = sources
                .iter()
                .find(|(prefix, _)| row[0].starts_with(prefix))
                .map(|(_, s)| (*s, report_aggregates(s)));
            "IQM, **last**"
        } else {
            "P(QT > X), last"
        };
        let (source, aggregates) = current
            .as_ref()
            .unwrap_or_else(|| panic!("no report for the row {:?}", row[0]));
        for (column, cell) in table.header[1..].iter().zip(&row[1..]) {
            let ours = normalise(&cell.replace("**", ""));
            let theirs = aggregates.get(&(report_row.to_string(), column.clone()));
            let absent = theirs.is_none_or(|t| t == "–");
            if (ours.is_empty() && absent) || theirs == Some(&ours) {
                checked += 1;
                continue;
            }
            wrong.push(format!(
                "README {:?} / {column}: {cell:?}, report {source} {report_row}: {theirs:?}",
                row[0]
            ));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    assert_eq!(
        checked,
        6 * 7,
        "the aggregate table's six rows of seven methods"
    );
}

#[test]
fn score_cells_parse_as_the_readme_and_reports_write_them() {
    assert_eq!(
        readme_score("**51.1 ± 1.8** (96.3)"),
        report_score("**51.1 ± 1.8** / 51.1 ± 1.8 (paper 96.3) ‡")
    );
    assert_eq!(
        readme_score("−4.3 ± 3.6 (57.3) ≡ DT"),
        report_score("-4.3 ± 3.6 / -2.9 ± 5.1 (paper 57.3) ≡ DT")
    );
    assert_eq!(
        readme_score("93.7 ± 3.8"),
        report_score("**93.7 ± 3.8** / 94.0 ± 3.0 (paper –)").map(|s| Score { bold: false, ..s })
    );
    assert_eq!(
        readme_score("32.9 ± 4.1 (497.9)"),
        report_score("32.9 ± 4.1 / 33.8 ± 3.9 (paper 497.9) [5 seeds] §")
    );
    assert_ne!(
        readme_score("50.2 ± 0.2 (42.3)"),
        report_score("50.2 ± 0.2 / 50.2 ± 0.2 (paper 42.3) (RTG as DT's)")
    );
    assert_ne!(
        readme_score("50.8 ± 0.6 (51.4)"),
        report_score("50.9 ± 0.8 / 51.6 ± 0.3 (paper 51.4)")
    );
}

#[test]
fn readme_protocol_table_quotes_its_report() {
    let table = readme_table("statistic");
    let aggregates = report_aggregates("protocol");
    let get = |row: &str, column: &str| {
        aggregates
            .get(&(row.to_string(), column.to_string()))
            .cloned()
            .unwrap_or_else(|| panic!("protocol report: no {row:?} / {column:?}"))
    };
    let mut wrong = Vec::new();
    for row in &table.rows {
        for (column, cell) in table.header[1..].iter().zip(&row[1..]) {
            let theirs = if row[0].starts_with("last") {
                get("IQM, **last**", column)
            } else if row[0].starts_with("best of") {
                get("IQM, best", column)
            } else if row[0].starts_with("*paper-style best*") {
                get("IQM, *paper-style best*", column)
            } else if row[0].starts_with("P(QT > X)") {
                if column == "QT" {
                    String::new()
                } else {
                    format!(
                        "{} / {}",
                        get("P(QT > X), last", column),
                        get("P(QT > X), *paper-style best*", column)
                    )
                }
            } else {
                panic!(
                    "the protocol table's row {:?} is not one the report has",
                    row[0]
                );
            };
            if normalise(&cell.replace("**", "")) != theirs {
                wrong.push(format!(
                    "{:?} / {column}: README {cell:?}, report {theirs:?}",
                    row[0]
                ));
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    assert_eq!(
        table.rows.len(),
        4,
        "last, best, paper-style best, P(QT > X)"
    );
}
