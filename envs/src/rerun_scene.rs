//! Static scene geometry logged to rerun, so recordings of datasets and rollouts show where
//! the walls and goals are.

use crate::maze2d::MazeLayout;

/// Height of the drawn walls; the ball moves in the z = 0 plane.
const WALL_HALF_HEIGHT: f32 = 0.25;

/// Logs the maze's walls (boxes) and goal (a point) as static entities under `path`.
pub fn log_maze(
    rec: &rerun::RecordingStream,
    path: &str,
    layout: &MazeLayout,
) -> Result<(), rerun::RecordingStreamError> {
    let boxes = layout.wall_boxes();
    rec.log_static(
        format!("{path}/walls"),
        &rerun::Boxes3D::from_centers_and_half_sizes(
            boxes.iter().map(|b| (b.center[0], b.center[1], 0.0)),
            boxes
                .iter()
                .map(|b| (b.half_extents[0], b.half_extents[1], WALL_HALF_HEIGHT)),
        )
        .with_colors([rerun::Color::from_rgb(110, 110, 120)])
        .with_fill_mode(rerun::FillMode::Solid),
    )?;
    let goal = layout.goal_point();
    rec.log_static(
        format!("{path}/goal"),
        &rerun::Points3D::new([(goal[0], goal[1], 0.0)])
            .with_radii([0.15])
            .with_colors([rerun::Color::from_rgb(40, 200, 80)])
            .with_labels(["goal"]),
    )?;
    Ok(())
}
