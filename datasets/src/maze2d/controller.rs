//! D4RL's waypoint controller (`d4rl/pointmaze/waypoint_controller.py`): follow the planner's
//! cell path with a PD law `a = clip(10·(waypoint − pos) − vel, −1, 1)`.

use qtbench_envs::maze2d::{cell_center, Cell, MazeLayout};
use rand::Rng;

use super::planner::GridPlanner;

/// Distance to a waypoint at which the controller moves on to the next one, and to the target
/// below which (with speed below [`SOLVE_SPEED`]) the target counts as reached.
pub const SOLVE_DISTANCE: f32 = 0.1;
pub const SOLVE_SPEED: f32 = 0.1;
pub const P_GAIN: f32 = 10.0;
pub const D_GAIN: f32 = -1.0;
/// Intermediate waypoints are moved by −U(0, 1)·0.2 per axis, as in D4RL.
pub const WAYPOINT_JITTER: f32 = 0.2;

/// Drives the ball to a target cell's centre through jittered cell-centre waypoints.
#[derive(Debug, Clone)]
pub struct WaypointController {
    planner: GridPlanner,
    target: Cell,
    waypoints: Vec<[f32; 2]>,
    next: usize,
}

impl WaypointController {
    pub fn new(layout: &MazeLayout) -> Self {
        Self {
            planner: GridPlanner::new(layout),
            target: layout.goal(),
            waypoints: vec![cell_center(layout.goal())],
            next: 0,
        }
    }

    pub fn target(&self) -> Cell {
        self.target
    }

    /// Plans from the cell containing `position` to `target`; intermediate waypoints are
    /// jittered with `rng`.
    pub fn set_target(
        &mut self,
        layout: &MazeLayout,
        position: [f32; 2],
        target: Cell,
        rng: &mut impl Rng,
    ) {
        let start = layout.cell_at(position).filter(|&c| !layout.is_wall(c));
        let path = start
            .and_then(|s| self.planner.path(s, target))
            .unwrap_or_else(|| vec![target]);
        self.waypoints = path
            .into_iter()
            .map(|cell| {
                let c = cell_center(cell);
                if cell == target {
                    c
                } else {
                    [
                        c[0] - rng.random::<f32>() * WAYPOINT_JITTER,
                        c[1] - rng.random::<f32>() * WAYPOINT_JITTER,
                    ]
                }
            })
            .collect();
        self.target = target;
        self.next = 0;
    }

    /// The action for the current state, and whether the target is reached (close and slow).
    pub fn act(&mut self, position: [f32; 2], velocity: [f32; 2]) -> ([f32; 2], bool) {
        let target = cell_center(self.target);
        let solved = norm(sub(position, target)) < SOLVE_DISTANCE && norm(velocity) < SOLVE_SPEED;
        let aim = if solved {
            target
        } else {
            self.waypoints[self.next]
        };
        let action = [
            (P_GAIN * (aim[0] - position[0]) + D_GAIN * velocity[0]).clamp(-1.0, 1.0),
            (P_GAIN * (aim[1] - position[1]) + D_GAIN * velocity[1]).clamp(-1.0, 1.0),
        ];
        if !solved
            && norm(sub(position, aim)) < SOLVE_DISTANCE
            && self.next + 1 < self.waypoints.len()
        {
            self.next += 1;
        }
        (action, solved)
    }
}

fn sub(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn norm(v: [f32; 2]) -> f32 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}
