//! D4RL maze2d layouts (`d4rl/pointmaze/maze_model.py`) and the grid geometry derived from them.
//!
//! Coordinates are cell-centred: the centre of cell (row, col) is the point (x, y) = (row, col),
//! each cell is a unit square, and a wall cell is the box [row ± 0.5] × [col ± 0.5].
//!
//! D4RL's raw MuJoCo qpos is this frame shifted by −0.2 on both axes (its walls sit at world
//! (row+1, col+1), the particle body at world (1.2, 1.2)), and D4RL places goals, resets and
//! planner waypoints at *integer* qpos. So every such point sits [`D4RL_ANCHOR_OFFSET`] off
//! its cell's centre towards +row, +col: qpos `(r, c)` is the point `(r + 0.2, c + 0.2)` here
//! ([`cell_anchor`]), and D4RL's `gridify_state` (rounding qpos) is [`anchor_cell`].

/// A grid cell as (row, col).
pub type Cell = (usize, usize);

/// One of the four D4RL point-maze layouts.
#[derive(Debug, Clone, PartialEq)]
pub struct MazeLayout {
    /// Short name as used in ids: `open`, `umaze`, `medium`, `large`.
    pub name: &'static str,
    /// Rows of `#` (wall), `O` (free) and `G` (goal, free).
    rows: Vec<Vec<bool>>,
    goal: Cell,
    /// Time limit of an evaluation episode (D4RL v1; open is v0).
    pub max_episode_steps: usize,
    /// Version suffix of the D4RL id.
    pub version: u32,
}

const OPEN: &str = "#######\n#OOOOO#\n#OOGOO#\n#OOOOO#\n#######";
const UMAZE: &str = "#####\n#GOO#\n###O#\n#OOO#\n#####";
const MEDIUM: &str =
    "########\n#OO##OO#\n#OO#OOO#\n##OOO###\n#OO#OOO#\n#O#OO#O#\n#OOO#OG#\n########";
const LARGE: &str = "############\n#OOOO#OOOOO#\n#O##O#O#O#O#\n#OOOOOO#OOO#\n#O####O###O#\n#OO#O#OOOOO#\n##O#O#O#O###\n#OO#OOO#OGO#\n############";

/// The most start cells a maze's stitching tasks have (OGBench's five tasks per maze).
pub const STITCH_TASKS: usize = 5;
/// The farthest a stitch dataset's episode goal lies from its start, in cell moves (OGBench's
/// stitch datasets: 4).
pub const STITCH_PIECE_MAX_DISTANCE: u32 = 4;
/// The nearest a stitching task's start lies to the goal: two moves more than a piece spans,
/// so a piece that overshoots its goal by a cell still joins no task to the goal.
pub const STITCH_TASK_MIN_DISTANCE: u32 = STITCH_PIECE_MAX_DISTANCE + 2;

/// Names of all layouts, in size order.
pub const LAYOUT_NAMES: [&str; 4] = ["open", "umaze", "medium", "large"];

/// The layouts with stitching tasks and stitch datasets (the open room has no cell far enough
/// from its goal).
pub const STITCH_LAYOUT_NAMES: [&str; 3] = ["umaze", "medium", "large"];

/// An axis-aligned wall box in the maze plane: centre and half extents.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallBox {
    pub center: [f32; 2],
    pub half_extents: [f32; 2],
}

impl MazeLayout {
    /// The layout with the given short name, or `None`.
    pub fn by_name(name: &str) -> Option<Self> {
        let (text, steps, version) = match name {
            "open" => (OPEN, 150, 0),
            "umaze" => (UMAZE, 300, 1),
            "medium" => (MEDIUM, 600, 1),
            "large" => (LARGE, 800, 1),
            _ => return None,
        };
        let name = LAYOUT_NAMES.iter().find(|n| **n == name)?;
        Some(Self::parse(name, text, steps, version))
    }

    fn parse(name: &'static str, text: &str, max_episode_steps: usize, version: u32) -> Self {
        let mut goal = None;
        let rows = text
            .lines()
            .enumerate()
            .map(|(r, line)| {
                line.chars()
                    .enumerate()
                    .map(|(c, ch)| {
                        if ch == 'G' {
                            goal = Some((r, c));
                        }
                        ch == '#'
                    })
                    .collect()
            })
            .collect();
        Self {
            name,
            rows,
            goal: goal.expect("every built-in layout has a goal cell"),
            max_episode_steps,
            version,
        }
    }

    pub fn height(&self) -> usize {
        self.rows.len()
    }

    pub fn width(&self) -> usize {
        self.rows[0].len()
    }

    /// The fixed evaluation goal cell.
    pub fn goal(&self) -> Cell {
        self.goal
    }

    /// The goal as a point: D4RL's integer qpos of the goal cell, 0.2 off its centre.
    pub fn goal_point(&self) -> [f32; 2] {
        cell_anchor(self.goal)
    }

    /// True for wall cells and for anything outside the grid.
    pub fn is_wall(&self, cell: Cell) -> bool {
        self.rows
            .get(cell.0)
            .and_then(|row| row.get(cell.1))
            .copied()
            .unwrap_or(true)
    }

    /// Free cells (the goal included) in row-major order: D4RL's `empty_and_goal_locations`.
    pub fn free_cells(&self) -> Vec<Cell> {
        (0..self.height())
            .flat_map(|r| (0..self.width()).map(move |c| (r, c)))
            .filter(|&cell| !self.is_wall(cell))
            .collect()
    }

    /// The cell whose square contains `point` (D4RL's `gridify_state`: rounding to the nearest
    /// centre), or `None` outside the grid.
    pub fn cell_at(&self, point: [f32; 2]) -> Option<Cell> {
        let r = point[0].round();
        let c = point[1].round();
        if r < 0.0 || c < 0.0 || r as usize >= self.height() || c as usize >= self.width() {
            return None;
        }
        Some((r as usize, c as usize))
    }

    /// Wall cells merged into maximal horizontal runs (along a row), so the physics world holds
    /// a few long boxes instead of one per cell. The union of the boxes equals the union of the
    /// wall cells exactly.
    pub fn wall_boxes(&self) -> Vec<WallBox> {
        let mut boxes = Vec::new();
        for r in 0..self.height() {
            let mut c = 0;
            while c < self.width() {
                if !self.is_wall((r, c)) {
                    c += 1;
                    continue;
                }
                let start = c;
                while c < self.width() && self.is_wall((r, c)) {
                    c += 1;
                }
                let len = (c - start) as f32;
                boxes.push(WallBox {
                    center: [r as f32, start as f32 + (len - 1.0) / 2.0],
                    half_extents: [0.5, len / 2.0],
                });
            }
        }
        boxes
    }

    /// Distance from `point` to the nearest wall cell's square (negative inside a wall).
    pub fn distance_to_walls(&self, point: [f32; 2]) -> f32 {
        let mut best = f32::INFINITY;
        for r in 0..self.height() {
            for c in 0..self.width() {
                if self.is_wall((r, c)) {
                    best = best.min(box_signed_distance(point, [r as f32, c as f32], [0.5, 0.5]));
                }
            }
        }
        best
    }

    /// Breadth-first distances in cell moves (up, down, left, right) from every cell to
    /// `target`, row-major (`u32::MAX` for walls and cells it cannot reach).
    pub fn distances_to(&self, target: Cell) -> Vec<u32> {
        let (height, width) = (self.height(), self.width());
        let mut field = vec![u32::MAX; width * height];
        if self.is_wall(target) {
            return field;
        }
        let mut queue = std::collections::VecDeque::from([target]);
        field[target.0 * width + target.1] = 0;
        while let Some((r, c)) = queue.pop_front() {
            let d = field[r * width + c];
            let around = [
                r.checked_sub(1).map(|r| (r, c)),
                Some((r + 1, c)),
                c.checked_sub(1).map(|c| (r, c)),
                Some((r, c + 1)),
            ];
            for next in around.into_iter().flatten() {
                if !self.is_wall(next) && field[next.0 * width + next.1] == u32::MAX {
                    field[next.0 * width + next.1] = d + 1;
                    queue.push_back(next);
                }
            }
        }
        field
    }

    /// The stitching tasks' start cells: up to [`STITCH_TASKS`] free cells farthest from the
    /// goal by breadth-first distance (ties in row-major order), each at least
    /// [`STITCH_TASK_MIN_DISTANCE`] moves away, so no piece of a stitch dataset (at most
    /// [`STITCH_PIECE_MAX_DISTANCE`] moves) joins one to the goal. Empty for the open room,
    /// whose cells are all within four moves of its goal.
    pub fn stitch_task_starts(&self) -> Vec<Cell> {
        let distance = self.distances_to(self.goal);
        let mut far: Vec<(u32, Cell)> = self
            .free_cells()
            .into_iter()
            .map(|cell| (distance[cell.0 * self.width() + cell.1], cell))
            .filter(|&(d, _)| d != u32::MAX && d >= STITCH_TASK_MIN_DISTANCE)
            .collect();
        // Farthest first; the sort is stable, so ties keep row-major order.
        far.sort_by_key(|&(d, _)| std::cmp::Reverse(d));
        far.into_iter().take(STITCH_TASKS).map(|(_, c)| c).collect()
    }

    /// The layout drawn with `#`, `O` and `G`, as D4RL writes it.
    pub fn to_ascii(&self) -> String {
        let mut out = String::new();
        for (r, row) in self.rows.iter().enumerate() {
            for (c, &wall) in row.iter().enumerate() {
                out.push(match (wall, (r, c) == self.goal) {
                    (true, _) => '#',
                    (false, true) => 'G',
                    (false, false) => 'O',
                });
            }
            out.push('\n');
        }
        out
    }
}

/// The centre of a cell.
pub fn cell_center(cell: Cell) -> [f32; 2] {
    [cell.0 as f32, cell.1 as f32]
}

/// How far D4RL's integer qpos of a cell lies from the cell's centre, on both axes.
pub const D4RL_ANCHOR_OFFSET: f32 = 0.2;

/// D4RL's integer qpos `(row, col)` in this frame: where D4RL puts a cell's goal, reset point
/// and (before jitter) waypoint, 0.2 off the centre towards +row, +col.
pub fn cell_anchor(cell: Cell) -> [f32; 2] {
    [
        cell.0 as f32 + D4RL_ANCHOR_OFFSET,
        cell.1 as f32 + D4RL_ANCHOR_OFFSET,
    ]
}

/// D4RL's `gridify_state`: the cell whose anchor is nearest (`round(qpos)`), which is not
/// always the cell containing the point (within 0.2 of a cell's −row/−col side it rounds to
/// the neighbour, possibly a wall). `None` below the grid's first row or column.
pub fn anchor_cell(point: [f32; 2]) -> Option<Cell> {
    let r = (point[0] - D4RL_ANCHOR_OFFSET).round();
    let c = (point[1] - D4RL_ANCHOR_OFFSET).round();
    (r >= 0.0 && c >= 0.0).then_some((r as usize, c as usize))
}

/// Signed distance from a point to an axis-aligned box (negative inside).
fn box_signed_distance(point: [f32; 2], center: [f32; 2], half: [f32; 2]) -> f32 {
    let dx = (point[0] - center[0]).abs() - half[0];
    let dy = (point[1] - center[1]).abs() - half[1];
    let outside = (dx.max(0.0).powi(2) + dy.max(0.0).powi(2)).sqrt();
    outside + dx.max(dy).min(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_round_trip_and_goals_match_d4rl() {
        let goals = [
            ("open", (2, 3)),
            ("umaze", (1, 1)),
            ("medium", (6, 6)),
            ("large", (7, 9)),
        ];
        for (name, goal) in goals {
            let layout = MazeLayout::by_name(name).unwrap();
            assert_eq!(layout.goal(), goal, "{name}");
            assert!(!layout.is_wall(goal));
        }
        assert_eq!(
            MazeLayout::by_name("umaze").unwrap().to_ascii(),
            format!("{UMAZE}\n")
        );
        assert_eq!(MazeLayout::by_name("large").unwrap().free_cells().len(), 46);
        assert!(MazeLayout::by_name("huge").is_none());
    }

    #[test]
    fn merged_wall_boxes_cover_exactly_the_wall_cells() {
        for name in LAYOUT_NAMES {
            let layout = MazeLayout::by_name(name).unwrap();
            let boxes = layout.wall_boxes();
            for r in 0..layout.height() {
                for c in 0..layout.width() {
                    let p = [r as f32, c as f32];
                    let covered = boxes
                        .iter()
                        .any(|b| box_signed_distance(p, b.center, b.half_extents) < -0.25);
                    assert_eq!(covered, layout.is_wall((r, c)), "{name} cell ({r},{c})");
                }
            }
        }
    }

    #[test]
    fn anchors_sit_where_d4rl_puts_integer_qpos() {
        // qpos (1, 1) of umaze's goal cell: 0.2 towards +row/+col from the centre (1, 1).
        assert_eq!(cell_anchor((1, 1)), [1.2, 1.2]);
        let umaze = MazeLayout::by_name("umaze").unwrap();
        assert_eq!(umaze.goal_point(), [1.2, 1.2]);
        // Its wall neighbours (0, 1) and (1, 0) are 0.7 away from the goal point, (2, 1) 0.3.
        assert!((umaze.distance_to_walls(umaze.goal_point()) - 0.3).abs() < 1e-6);
        // gridify rounds qpos = point − 0.2: the cell containing a point, except within 0.2
        // of its −row/−col side, where D4RL rounds to the neighbour.
        assert_eq!(anchor_cell([3.0, 1.0]), Some((3, 1)));
        assert_eq!(anchor_cell([3.49, 1.0]), Some((3, 1)));
        assert_eq!(anchor_cell([2.75, 0.75]), Some((3, 1)));
        // (2.65, 1.0) lies in cell (3, 1) but rounds to (2, 1): umaze's wall.
        assert_eq!(umaze.cell_at([2.65, 1.0]), Some((3, 1)));
        assert_eq!(anchor_cell([2.65, 1.0]), Some((2, 1)));
        assert_eq!(anchor_cell([-0.4, 1.0]), None);
    }

    #[test]
    fn distance_to_walls_at_known_points() {
        let layout = MazeLayout::by_name("open").unwrap();
        // Cell (1,1) touches the outer walls at row 0.5 and col 0.5.
        assert!((layout.distance_to_walls([1.0, 1.0]) - 0.5).abs() < 1e-6);
        assert!((layout.distance_to_walls([2.0, 3.0]) - 1.5).abs() < 1e-6);
        assert!(layout.distance_to_walls([0.0, 3.0]) < 0.0);
    }
}
