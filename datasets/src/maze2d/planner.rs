//! Shortest paths over the free cells of a maze, D4RL's grid planner.
//!
//! D4RL runs 50 sweeps of Q-iteration (γ 0.99) on the deterministic 4-connected grid and rolls
//! out the greedy policy; on such a grid that greedy rollout is a shortest path, which a
//! breadth-first search from the target gives exactly while every distance stays below the 50
//! sweeps (the largest maze's longest path is 20 moves; a test checks). Equal-length paths are
//! split as `np.argmax` splits equal Q-values: the first move in gridcraft's action order.

use qtbench_envs::maze2d::{Cell, MazeLayout};

/// Moves as (Δrow, Δcol) in gridcraft's action order (`grid_env.py`: UP = (0, −1),
/// DOWN = (0, +1), LEFT = (−1, 0), RIGHT = (+1, 0) on its (row, col) grid; NOOP, action 0, never
/// wins away from the target); ties between equally short paths go to the earlier move.
pub const MOVES: [(isize, isize); 4] = [(0, -1), (0, 1), (-1, 0), (1, 0)];

/// Distance fields to every free cell of one maze, computed once.
#[derive(Debug, Clone)]
pub struct GridPlanner {
    width: usize,
    height: usize,
    /// `distance[target][cell]`: steps from `cell` to `target`, `u32::MAX` if unreachable or a wall.
    distance: Vec<Vec<u32>>,
}

impl GridPlanner {
    pub fn new(layout: &MazeLayout) -> Self {
        let (height, width) = (layout.height(), layout.width());
        let mut distance = vec![Vec::new(); width * height];
        for target in layout.free_cells() {
            distance[target.0 * width + target.1] = layout.distances_to(target);
        }
        Self {
            width,
            height,
            distance,
        }
    }

    fn index(&self, cell: Cell) -> Option<usize> {
        (cell.0 < self.height && cell.1 < self.width).then(|| cell.0 * self.width + cell.1)
    }

    /// Steps from `from` to `to` along free cells, or `None` if either is a wall or unreachable.
    pub fn distance(&self, from: Cell, to: Cell) -> Option<u32> {
        let field = self.distance.get(self.index(to)?)?;
        match *field.get(self.index(from)?)? {
            u32::MAX => None,
            d => Some(d),
        }
    }

    /// The cells visited on a shortest path from `from` to `to`, excluding `from` and ending
    /// with `to`; `[to]` when they coincide, `None` when no path exists.
    ///
    /// `from` may be a wall cell (D4RL's rounding puts a ball within 0.2 of a wall into it):
    /// as Q-iteration does there, the first move goes to the free neighbour nearest to `to`.
    pub fn path(&self, from: Cell, to: Cell) -> Option<Vec<Cell>> {
        let (mut cell, mut path) = match self.distance(from, to) {
            Some(_) => (from, Vec::new()),
            None => {
                self.distance(to, to)?;
                let first = MOVES
                    .iter()
                    .filter_map(|&m| step(from, m))
                    .filter_map(|next| Some((self.distance(next, to)?, next)))
                    .min_by_key(|&(d, _)| d)?
                    .1;
                (first, vec![first])
            }
        };
        let mut d = self.distance(cell, to)?;
        if d == 0 {
            if path.is_empty() {
                path.push(to);
            }
            return Some(path);
        }
        path.reserve(d as usize);
        while d > 0 {
            cell = MOVES
                .iter()
                .filter_map(|&m| step(cell, m))
                .find(|&next| self.distance(next, to) == Some(d - 1))
                .expect("a cell at distance d has a neighbour at distance d - 1");
            d -= 1;
            path.push(cell);
        }
        Some(path)
    }
}

fn step(cell: Cell, (dr, dc): (isize, isize)) -> Option<Cell> {
    Some((
        cell.0.checked_add_signed(dr)?,
        cell.1.checked_add_signed(dc)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use qtbench_envs::maze2d::LAYOUT_NAMES;

    #[test]
    fn planner_reaches_every_free_cell_from_every_free_cell() {
        for name in LAYOUT_NAMES {
            let layout = MazeLayout::by_name(name).unwrap();
            let planner = GridPlanner::new(&layout);
            let cells = layout.free_cells();
            for &from in &cells {
                for &to in &cells {
                    let path = planner
                        .path(from, to)
                        .unwrap_or_else(|| panic!("{name}: no path {from:?} -> {to:?}"));
                    assert_eq!(*path.last().unwrap(), to);
                    let expected_len = planner.distance(from, to).unwrap().max(1) as usize;
                    assert_eq!(path.len(), expected_len, "{name} {from:?}->{to:?}");
                    let mut prev = from;
                    for &cell in &path {
                        assert!(!layout.is_wall(cell), "{name}: path enters wall {cell:?}");
                        let manhattan = prev.0.abs_diff(cell.0) + prev.1.abs_diff(cell.1);
                        assert!(manhattan <= 1, "{name}: jump {prev:?} -> {cell:?}");
                        prev = cell;
                    }
                }
            }
        }
    }

    #[test]
    fn known_shortest_distances() {
        let umaze = MazeLayout::by_name("umaze").unwrap();
        let planner = GridPlanner::new(&umaze);
        // From the bottom-left (3,1) around the U to the goal (1,1): 6 moves.
        assert_eq!(planner.distance((3, 1), (1, 1)), Some(6));
        assert_eq!(planner.distance((0, 0), (1, 1)), None);
        let large = MazeLayout::by_name("large").unwrap();
        assert_eq!(GridPlanner::new(&large).distance((1, 1), (7, 9)), Some(14));
    }

    #[test]
    fn every_distance_is_within_d4rls_fifty_q_iteration_sweeps() {
        for name in LAYOUT_NAMES {
            let layout = MazeLayout::by_name(name).unwrap();
            let planner = GridPlanner::new(&layout);
            let cells = layout.free_cells();
            let longest = cells
                .iter()
                .flat_map(|&a| cells.iter().map(move |&b| (a, b)))
                .map(|(a, b)| planner.distance(a, b).unwrap())
                .max()
                .unwrap();
            assert!(longest < 50, "{name}: {longest}");
        }
    }

    #[test]
    fn ties_break_in_gridcrafts_action_order() {
        // Open room, (1,1) -> (3,3): every monotone path is shortest. Gridcraft tries
        // "UP" (col − 1), "DOWN" (col + 1), "LEFT" (row − 1), "RIGHT" (row + 1) in that
        // order, so the greedy rollout moves along the column first, then down the rows.
        let open = MazeLayout::by_name("open").unwrap();
        let planner = GridPlanner::new(&open);
        assert_eq!(
            planner.path((1, 1), (3, 3)).unwrap(),
            vec![(1, 2), (1, 3), (2, 3), (3, 3)]
        );
        assert_eq!(
            planner.path((3, 5), (1, 3)).unwrap(),
            vec![(3, 4), (3, 3), (2, 3), (1, 3)]
        );
        // From a wall cell (where D4RL's rounding can put a ball) the first move enters the
        // free neighbour nearest the target; umaze's wall (2,1) borders (1,1) and (3,1).
        let umaze = MazeLayout::by_name("umaze").unwrap();
        let planner = GridPlanner::new(&umaze);
        assert_eq!(
            planner.path((2, 1), (1, 3)).unwrap(),
            vec![(1, 1), (1, 2), (1, 3)]
        );
        assert_eq!(planner.path((2, 1), (3, 2)).unwrap(), vec![(3, 1), (3, 2)]);
        assert_eq!(planner.path((2, 1), (1, 1)).unwrap(), vec![(1, 1)]);
    }
}
