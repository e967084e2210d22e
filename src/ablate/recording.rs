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
        let env_id = r.train_result["summary"]["env_id"]
            .as_str()
            .unwrap_or_default()
            .to_string();
        let env = maze
            .then(|| qtbench_envs::make_maze2d(&env_id).ok())
            .flatten();
        if let Some(env) = env.as_ref().filter(|_| mazes_drawn.insert(r.row.clone())) {
            let row_root = format!("{}/{}", part(table.name), part(&r.row));
            rec.set_time_sequence("step", 0);
            qtbench_envs::rerun_scene::log_maze(&rec, &format!("{row_root}/maze"), env.layout())?;
            log_task_starts(&rec, &format!("{row_root}/task_starts"), env.task_starts())?;
            let data_dir = plan::dataset_dir(&args.data, preset, &r.dataset);
            if let Ok(dataset) = qtbench_datasets::load(&data_dir) {
                log_trajectories(&rec, &format!("{row_root}/data"), &dataset.transitions)?;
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
            if let Some(env) = &env {
                if let Some(line) = progress_line(env.layout(), &episodes) {
                    eprintln!("{root}: {line}");
                }
            }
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

/// Trajectories a maze row's recording draws from its dataset: enough to see its structure
/// (a stitch dataset's pieces, a D4RL-style dataset's goal segments) in a small file.
#[cfg(feature = "rerun")]
const TRAJECTORIES_DRAWN: usize = 60;

/// The first [`TRAJECTORIES_DRAWN`] trajectories of `data` (cut at timeouts and goal
/// switches), each its own line strip.
#[cfg(feature = "rerun")]
fn log_trajectories(
    rec: &rerun::RecordingStream,
    path: &str,
    data: &qtbench_datasets::format::Transitions,
) -> Result<()> {
    use qtbench_datasets::format::TrajectorySplit;
    let strips: Vec<Vec<[f32; 3]>> = data
        .trajectories(TrajectorySplit::GoalSwitches)
        .into_iter()
        .take(TRAJECTORIES_DRAWN)
        .map(|range| {
            range
                .map(|t| {
                    let o = data.observation(t);
                    [o[0], o[1], 0.0]
                })
                .collect()
        })
        .collect();
    rec.log(path, &rerun::LineStrips3D::new(strips).with_radii([0.02]))?;
    Ok(())
}

/// The evaluation's start cells (a stitching task's), as points.
#[cfg(feature = "rerun")]
fn log_task_starts(
    rec: &rerun::RecordingStream,
    path: &str,
    starts: &[qtbench_envs::maze2d::Cell],
) -> Result<()> {
    if starts.is_empty() {
        return Ok(());
    }
    let points: Vec<[f32; 3]> = starts
        .iter()
        .map(|&(r, c)| [r as f32, c as f32, 0.0])
        .collect();
    let labels: Vec<String> = (0..starts.len()).map(|i| format!("task {i}")).collect();
    rec.log(
        path,
        &rerun::Points3D::new(points)
            .with_radii([0.15])
            .with_labels(labels)
            .with_colors([rerun::Color::from_rgb(40, 120, 230)]),
    )?;
    Ok(())
}

/// How far a maze path got: breadth-first moves from the goal where it started and at its
/// closest (None for a path that never stands on a free cell).
#[cfg_attr(not(feature = "rerun"), allow(dead_code))]
pub(crate) fn path_progress(
    layout: &qtbench_envs::maze2d::MazeLayout,
    path: &[[f32; 2]],
) -> Option<(u32, u32)> {
    let distance = layout.distances_to(layout.goal());
    let moves = |p: &[f32; 2]| {
        layout
            .cell_at(*p)
            .map(|(r, c)| distance[r * layout.width() + c])
            .filter(|&d| d != u32::MAX)
    };
    let start = path.iter().find_map(moves)?;
    let closest = path.iter().filter_map(moves).min()?;
    Some((start, closest))
}

/// One line on what a run's last evaluation did in the maze: mean moves from the goal at the
/// start and at the closest, and how many episodes stood in the goal's cell.
#[cfg_attr(not(feature = "rerun"), allow(dead_code))]
pub(crate) fn progress_line(
    layout: &qtbench_envs::maze2d::MazeLayout,
    episodes: &[Vec<[f32; 2]>],
) -> Option<String> {
    let progress: Vec<(u32, u32)> = episodes
        .iter()
        .filter_map(|p| path_progress(layout, p))
        .collect();
    if progress.is_empty() {
        return None;
    }
    let n = progress.len() as f64;
    let mean = |f: fn(&(u32, u32)) -> u32| progress.iter().map(|p| f(p) as f64).sum::<f64>() / n;
    Some(format!(
        "last evaluation's {} episodes start {:.1} moves from the goal on average and come \
         within {:.1}; {} reach its cell",
        progress.len(),
        mean(|p| p.0),
        mean(|p| p.1),
        progress.iter().filter(|p| p.1 == 0).count()
    ))
}

/// The slug of the cell a record belongs to.
#[cfg(feature = "rerun")]
pub(crate) fn plan_slug(table: &Table, r: &RunRecord) -> String {
    table
        .cell(&r.row, &r.column)
        .map(|c| c.slug())
        .unwrap_or_else(|| part(&format!("{}--{}", r.row, r.column)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use qtbench_envs::maze2d::MazeLayout;

    #[test]
    fn a_path_is_measured_in_moves_from_the_goal() {
        let layout = MazeLayout::by_name("umaze").unwrap();
        let distance = layout.distances_to(layout.goal());
        let at = |(r, c): (usize, usize)| distance[r * layout.width() + c];
        let far = layout
            .free_cells()
            .into_iter()
            .max_by_key(|&c| at(c))
            .unwrap();
        let centre = |(r, c): (usize, usize)| [r as f32, c as f32];
        // From the farthest cell, one step towards the goal and back, then outside the grid.
        let nearer = layout
            .free_cells()
            .into_iter()
            .find(|&c| at(c) + 1 == at(far))
            .unwrap();
        let path = [centre(far), centre(nearer), centre(far), [-5.0, -5.0]];
        assert_eq!(path_progress(&layout, &path), Some((at(far), at(far) - 1)));
        let home = [centre(far), centre(layout.goal())];
        assert_eq!(path_progress(&layout, &home), Some((at(far), 0)));
        assert_eq!(path_progress(&layout, &[[-5.0, -5.0]]), None);
        let line = progress_line(&layout, &[path.to_vec(), home.to_vec()]).unwrap();
        let expected = format!(
            "last evaluation's 2 episodes start {:.1} moves from the goal on average and come \
             within {:.1}; 1 reach its cell",
            at(far) as f64,
            (at(far) - 1) as f64 / 2.0
        );
        assert_eq!(line, expected);
    }
}
