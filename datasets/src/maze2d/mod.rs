//! maze2d behaviour: D4RL's grid planner, waypoint controller and continuous collection run.

mod collect;
mod controller;
mod planner;

pub use collect::{collect_maze2d, Maze2dCollectConfig};
pub use controller::WaypointController;
pub use planner::GridPlanner;
