//! rerun recordings of collected data: the maze, the goal and the behaviour's trajectories.

use std::path::Path;

use qtbench_envs::maze2d::MazeLayout;
use qtbench_envs::rerun_scene::log_maze;

use crate::format::{TrajectorySplit, Transitions};

/// Writes `path` (`.rrd`) with the maze of `layout`, the first `max_steps` transitions of `data`
/// as the ball's position and behaviour goal on a `step` timeline, and each goal segment as a
/// line strip.
pub fn record_maze2d(
    path: &Path,
    layout: &MazeLayout,
    data: &Transitions,
    max_steps: usize,
) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let rec = rerun::RecordingStreamBuilder::new("qtbench-collect").save(path)?;
    log_maze(&rec, "maze", layout)?;
    let steps = data.len().min(max_steps);
    for (i, range) in data
        .trajectories(TrajectorySplit::GoalSwitches)
        .into_iter()
        .take_while(|r| r.start < steps)
        .enumerate()
    {
        let end = range.end.min(steps);
        rec.set_time_sequence("step", range.start as i64);
        let strip: Vec<[f32; 3]> = (range.start..end)
            .map(|t| {
                let o = data.observation(t);
                [o[0], o[1], 0.0]
            })
            .collect();
        rec.log(
            "dataset/segment",
            &rerun::LineStrips3D::new([strip]).with_labels([format!("segment {i}")]),
        )?;
    }
    for t in 0..steps {
        rec.set_time_sequence("step", t as i64);
        let o = data.observation(t);
        rec.log(
            "dataset/ball",
            &rerun::Points3D::new([(o[0], o[1], 0.0)]).with_radii([0.1]),
        )?;
        if !data.goals.is_empty() {
            rec.log(
                "dataset/behaviour_goal",
                &rerun::Points3D::new([(data.goals[2 * t], data.goals[2 * t + 1], 0.0)])
                    .with_radii([0.08])
                    .with_colors([rerun::Color::from_rgb(230, 160, 30)]),
            )?;
        }
        rec.log(
            "dataset/reward",
            &rerun::Scalars::single(data.rewards[t] as f64),
        )?;
    }
    rec.flush_blocking()?;
    Ok(())
}

/// Writes `path` (`.rrd`) with a locomotion body replayed from the first `max_steps`
/// transitions of `data`: the link capsules on a `step` timeline, plus reward and torso height.
///
/// Observations exclude the root x (as in Gymnasium), so the body is placed at an x integrated
/// from the observed forward velocity; heights, angles and the gait are exact.
pub fn record_locomotion(
    path: &Path,
    env_id: &str,
    data: &Transitions,
    max_steps: usize,
) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let base = env_id.strip_suffix("-delayed").unwrap_or(env_id);
    let mut env = qtbench_envs::make_locomotion(base)?;
    let dt = env.task().control_period;
    let rec = rerun::RecordingStreamBuilder::new("qtbench-collect").save(path)?;
    qtbench_envs::rerun_scene::log_floor(&rec, "scene")?;
    let dof = env.body().dof();
    let mut x = 0.0f32;
    let steps = data.len().min(max_steps);
    for t in 0..steps {
        let o = data.next_observation(t);
        let qpos: Vec<f32> = std::iter::once(x)
            .chain(o[..dof - 1].iter().copied())
            .collect();
        let qvel = &o[dof - 1..];
        x += qvel[0] * dt;
        env.set_mujoco_state(&qpos, qvel);
        rec.set_time_sequence("step", t as i64);
        qtbench_envs::rerun_scene::log_body(&rec, "body", env.body())?;
        rec.log(
            "dataset/reward",
            &rerun::Scalars::single(data.rewards[t] as f64),
        )?;
        rec.log("dataset/torso_height", &rerun::Scalars::single(o[0] as f64))?;
        if data.terminals[t] || data.timeouts[t] {
            x = 0.0;
        }
    }
    rec.flush_blocking()?;
    Ok(())
}
