//! D4RL's waypoint controller (`d4rl/pointmaze/waypoint_controller.py`): follow the planner's
//! cell path with a PD law `a = clip(10·(waypoint − pos) − vel, −1, 1)`.
//!
//! Every point is where D4RL puts it relative to the walls (see `qtbench_envs::maze2d`): the
//! target is the goal cell's integer qpos ([`cell_anchor`]), intermediate waypoints that point
//! minus U(0, 0.2) per axis, and the start cell is D4RL's rounding of the position
//! ([`anchor_cell`]).
//!
//! D4RL's "reached" test compares the distance with 0.1 and, meant as a speed check, the
//! displacement since the previous call with 0.1. The previous location is overwritten at every
//! call, so that is the per-step displacement (≤ 0.05 at the clipped speed 5 and dt 0.01) and
//! always passes: waypoints and goals count as reached on distance alone, and the behaviour
//! flies through its goals without braking. This controller keeps that rule.

use qtbench_envs::maze2d::{anchor_cell, cell_anchor, Cell, MazeLayout};
use rand::Rng;

use super::planner::GridPlanner;

/// Distance to a waypoint or the target below which it counts as reached.
pub const SOLVE_DISTANCE: f32 = 0.1;
/// Bound on the displacement since the previous call (D4RL's `vel_thresh`); see the module
/// documentation for why it never binds within an episode.
pub const SOLVE_DISPLACEMENT: f32 = 0.1;
pub const P_GAIN: f32 = 10.0;
pub const D_GAIN: f32 = -1.0;
/// Intermediate waypoints are moved by −U(0, 1)·0.2 per axis, as in D4RL.
pub const WAYPOINT_JITTER: f32 = 0.2;

/// Drives the ball to a target cell's integer qpos through jittered waypoints.
#[derive(Debug, Clone)]
pub struct WaypointController {
    planner: GridPlanner,
    /// D4RL's `_target`; `None` until the first plan.
    target: Option<Cell>,
    waypoints: Vec<[f32; 2]>,
    next: usize,
    /// D4RL's `_waypoint_prev_loc`: the previous call's position (the start cell's anchor
    /// right after a new plan).
    previous_position: [f32; 2],
}

impl WaypointController {
    pub fn new(layout: &MazeLayout) -> Self {
        Self {
            planner: GridPlanner::new(layout),
            target: None,
            waypoints: vec![cell_anchor(layout.goal())],
            next: 0,
            previous_position: cell_anchor(layout.goal()),
        }
    }

    /// The cell driven to; `None` before the first [`Self::set_target`].
    pub fn target(&self) -> Option<Cell> {
        self.target
    }

    /// The current plan's waypoints; the last one is the target's anchor.
    pub fn waypoints(&self) -> &[[f32; 2]] {
        &self.waypoints
    }

    /// Plans from the ball's rounded cell to `target`; intermediate waypoints are jittered with
    /// `rng`. (D4RL's controller re-plans only when the gridified target changes; the data
    /// collection keeps that rule, see `collect_maze2d`.)
    pub fn set_target(
        &mut self,
        layout: &MazeLayout,
        position: [f32; 2],
        target: Cell,
        rng: &mut impl Rng,
    ) {
        let start =
            anchor_cell(position).filter(|&(r, c)| r < layout.height() && c < layout.width());
        let path = start
            .and_then(|s| self.planner.path(s, target))
            .unwrap_or_else(|| vec![target]);
        let anchor = cell_anchor(target);
        self.waypoints = path
            .into_iter()
            .map(|cell| {
                let a = cell_anchor(cell);
                if cell == target {
                    a
                } else {
                    [
                        a[0] - rng.random::<f32>() * WAYPOINT_JITTER,
                        a[1] - rng.random::<f32>() * WAYPOINT_JITTER,
                    ]
                }
            })
            .collect();
        debug_assert_eq!(self.waypoints.last(), Some(&anchor));
        self.previous_position = start.map_or(position, cell_anchor);
        self.target = Some(target);
        self.next = 0;
    }

    /// The action for the current state, and whether the target counts as reached (D4RL's
    /// `done`).
    pub fn act(&mut self, position: [f32; 2], velocity: [f32; 2]) -> ([f32; 2], bool) {
        let target = *self.waypoints.last().expect("a plan has its target");
        let displacement = norm(sub(self.previous_position, position));
        let solved =
            norm(sub(position, target)) < SOLVE_DISTANCE && displacement < SOLVE_DISPLACEMENT;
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
            && displacement < SOLVE_DISPLACEMENT
            && self.next + 1 < self.waypoints.len()
        {
            self.next += 1;
        }
        self.previous_position = position;
        (action, solved)
    }
}

fn sub(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn norm(v: [f32; 2]) -> f32 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}
