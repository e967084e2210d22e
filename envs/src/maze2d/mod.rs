//! D4RL-style maze2d: a point mass driven through a maze towards a fixed goal.

mod env;
mod layout;

pub use env::{
    implicit_damped_velocity, Maze2dEnv, RewardKind, ACTUATOR_GEAR, BALL_DENSITY, BALL_MASS,
    BALL_RADIUS, DT, JOINT_DAMPING, MAX_SPEED,
};
pub use layout::{
    anchor_cell, cell_anchor, cell_center, Cell, MazeLayout, WallBox, D4RL_ANCHOR_OFFSET,
    LAYOUT_NAMES, STITCH_LAYOUT_NAMES, STITCH_PIECE_MAX_DISTANCE, STITCH_TASKS,
    STITCH_TASK_MIN_DISTANCE,
};
