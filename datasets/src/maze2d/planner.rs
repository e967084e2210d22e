//! Shortest paths over the free cells of a maze, D4RL's grid planner.
//!
//! D4RL runs 50 sweeps of Q-iteration (γ 0.99) on the deterministic 4-connected grid and rolls
//! out the greedy policy; on such a grid that greedy rollout is a shortest path, which a
//! breadth-first search from the target gives exactly (and for any maze size).

use std::collections::VecDeque;

use qtbench_envs::maze2d::{Cell, MazeLayout};

/// Moves in a fixed order; ties between equally short paths go to the earlier move.
const MOVES: [(isize, isize); 4] = [(-1, 0), (1, 0), (0, -1), (0, 1)];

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
            let mut field = vec![u32::MAX; width * height];
            let mut queue = VecDeque::from([target]);
            field[target.0 * width + target.1] = 0;
            while let Some(cell) = queue.pop_front() {
                let d = field[cell.0 * width + cell.1];
                for next in neighbours(layout, cell) {
                    let slot = &mut field[next.0 * width + next.1];
                    if *slot == u32::MAX {
                        *slot = d + 1;
                        queue.push_back(next);
                    }
                }
            }
            distance[target.0 * width + target.1] = field;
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
    pub fn path(&self, from: Cell, to: Cell) -> Option<Vec<Cell>> {
        let mut d = self.distance(from, to)?;
        if d == 0 {
            return Some(vec![to]);
        }
        let mut path = Vec::with_capacity(d as usize);
        let mut cell = from;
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

fn neighbours(layout: &MazeLayout, cell: Cell) -> impl Iterator<Item = Cell> + '_ {
    MOVES
        .iter()
        .filter_map(move |&m| step(cell, m))
        .filter(|&c| !layout.is_wall(c))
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
}
