//! `ablate --record`: one rerun recording of a table's finished runs.

#[cfg(feature = "rerun")]
use std::fs;

use anyhow::Result;

#[cfg(feature = "rerun")]
use crate::ablate as plan;
use crate::ablate::options::Options;
#[cfg(feature = "rerun")]
use crate::ablate::report::RunRecord;
#[cfg(feature = "rerun")]
use crate::ablate::runner::current_records;
use crate::ablate::{Preset, Table};

/// An entity-path part: letters, digits, `-` and `_` only.
pub(crate) fn part(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

#[cfg(not(feature = "rerun"))]
pub(crate) fn record(args: &Options, _: &Table, _: &Preset) -> Result<()> {
    if args.record.is_some() {
        anyhow::bail!("this build has no rerun support; rebuild with the default `rerun` feature");
    }
    let _ = part;
    Ok(())
}

#[cfg(feature = "rerun")]
pub(crate) fn record(args: &Options, table: &Table, preset: &Preset) -> Result<()> {
    let Some(path) = &args.record else {
        return Ok(());
    };
    let dir = plan::table_dir(&args.results, table, preset);
    let records = current_records(&dir, table, preset)?;
    let rec = rerun::RecordingStreamBuilder::new("qtbench-ablate").save(path)?;
    let mut mazes_drawn = std::collections::HashSet::new();
    for r in &records {
        let root = format!(
            "{}/{}/{}/s{}",
            part(table.name),
            part(&r.row),
            part(&r.column),
            r.seed
        );
        let maze = qtbench_envs::EnvFamily::is_maze(&r.dataset);
        if maze && mazes_drawn.insert(r.row.clone()) {
            let env_id = r.train_result["summary"]["env_id"]
                .as_str()
                .unwrap_or_default()
                .to_string();
            if let Ok(env) = qtbench_envs::make_maze2d(&env_id) {
                qtbench_envs::rerun_scene::log_maze(
                    &rec,
                    &format!("{}/{}/maze", part(table.name), part(&r.row)),
                    env.layout(),
                )?;
            }
        }
        if let Some(evaluations) = r.train_result["summary"]["evaluations"].as_array() {
            for e in evaluations {
                let (Some(step), Some(score)) = (e[0].as_i64(), e[1]["mean_normalized"].as_f64())
                else {
                    continue;
                };
                rec.set_time_sequence("step", step);
                rec.log(
                    format!("{root}/eval/normalized_score"),
                    &rerun::Scalars::single(score),
                )?;
            }
        }
        let run_dir = dir
            .join("runs")
            .join(format!("{}-s{}", plan_slug(table, r), r.seed));
        if let Ok(log) = fs::read_to_string(run_dir.join("log.jsonl")) {
            for line in log.lines() {
                let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
                    continue;
                };
                if v["kind"] != "train" {
                    continue;
                }
                let Some(metrics) = v["metrics"].as_object() else {
                    continue;
                };
                let Some(step) = metrics.get("step").and_then(|s| s.as_i64()) else {
                    continue;
                };
                rec.set_time_sequence("step", step + 1);
                for (name, value) in metrics.iter().filter(|(k, _)| *k != "step") {
                    if let Some(value) = value.as_f64() {
                        rec.log(
                            format!("{root}/train/{}", part(name)),
                            &rerun::Scalars::single(value),
                        )?;
                    }
                }
            }
        }
        if let Ok(bytes) = fs::read(run_dir.join("last_eval_paths.json")) {
            let paths: serde_json::Value = serde_json::from_slice(&bytes)?;
            let episodes: Vec<Vec<[f32; 2]>> =
                serde_json::from_value(paths["episodes"].clone()).unwrap_or_default();
            if maze {
                rec.set_time_sequence("step", paths["step"].as_i64().unwrap_or(0));
                let strips: Vec<Vec<[f32; 3]>> = episodes
                    .iter()
                    .map(|p| p.iter().map(|q| [q[0], q[1], 0.0]).collect())
                    .collect();
                rec.log(
                    format!("{root}/last_eval/paths"),
                    &rerun::LineStrips3D::new(strips),
                )?;
            } else {
                for (e, episode) in episodes.iter().enumerate() {
                    for (t, o) in episode.iter().enumerate() {
                        rec.set_time_sequence("env_step", t as i64);
                        rec.log(
                            format!("{root}/last_eval/episode{e}/obs0"),
                            &rerun::Scalars::single(o[0] as f64),
                        )?;
                        rec.log(
                            format!("{root}/last_eval/episode{e}/obs1"),
                            &rerun::Scalars::single(o[1] as f64),
                        )?;
                    }
                }
            }
        }
    }
    rec.flush_blocking()?;
    eprintln!("recording -> {}", path.display());
    Ok(())
}

/// The slug of the cell a record belongs to.
#[cfg(feature = "rerun")]
pub(crate) fn plan_slug(table: &Table, r: &RunRecord) -> String {
    table
        .cell(&r.row, &r.column)
        .map(|c| c.slug())
        .unwrap_or_else(|| part(&format!("{}--{}", r.row, r.column)))
}
