//! maze2d behaviour: D4RL's grid planner, waypoint controller and continuous collection run,
//! and the short pieces of the stitch datasets.

mod collect;
mod controller;
mod planner;
mod stitch;

pub use collect::{collect_maze2d, Maze2dCollectConfig};
pub use controller::WaypointController;
pub use planner::GridPlanner;
pub use stitch::{collect_maze2d_stitch, StitchCollectConfig};
