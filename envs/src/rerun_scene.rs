//! Static scene geometry logged to rerun, so recordings of datasets and rollouts show where
//! the walls and goals are.

use crate::locomotion::PlanarBody;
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

/// Logs a floor strip (static) under `path`, for the locomotion bodies.
pub fn log_floor(
    rec: &rerun::RecordingStream,
    path: &str,
) -> Result<(), rerun::RecordingStreamError> {
    rec.log_static(
        format!("{path}/floor"),
        &rerun::Boxes3D::from_centers_and_half_sizes([(50.0, 0.0, -0.01)], [(60.0, 1.0, 0.01)])
            .with_colors([rerun::Color::from_rgb(200, 215, 200)])
            .with_fill_mode(rerun::FillMode::Solid),
    )?;
    Ok(())
}

/// Logs the body's capsules at the recording's current time under `path/links`.
pub fn log_body(
    rec: &rerun::RecordingStream,
    path: &str,
    body: &PlanarBody,
) -> Result<(), rerun::RecordingStreamError> {
    let capsules = body.capsules_world();
    let mut lengths = Vec::with_capacity(capsules.len());
    let mut radii = Vec::with_capacity(capsules.len());
    let mut translations = Vec::with_capacity(capsules.len());
    let mut rotations = Vec::with_capacity(capsules.len());
    for (start, end, radius) in capsules {
        let direction = end - start;
        let length = direction.length();
        // rerun's capsules run along +z from their translation.
        let q = if length > 0.0 {
            rapier3d::math::Rotation::from_rotation_arc(
                rapier3d::math::Vector::Z,
                direction / length,
            )
        } else {
            rapier3d::math::Rotation::IDENTITY
        };
        lengths.push(length);
        radii.push(radius);
        translations.push((start.x, start.y, start.z));
        rotations.push(rerun::Quaternion::from_xyzw([q.x, q.y, q.z, q.w]));
    }
    rec.log(
        format!("{path}/links"),
        &rerun::Capsules3D::from_lengths_and_radii(lengths, radii)
            .with_translations(translations)
            .with_quaternions(rotations)
            .with_colors([rerun::Color::from_rgb(204, 153, 102)]),
    )?;
    Ok(())
}
