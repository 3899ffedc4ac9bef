//! The walkable grid of a layout (where the simulated robot may stand) and shortest paths on it.

use std::collections::VecDeque;

use serde::Serialize;

use super::layout::{Layout, OVERHEAD_CLEARANCE_M};
use crate::core::grid_search::{octile_distance, GridSearch, Priority, MOVES_8};

/// Grid cell size, metres.
pub(crate) const NAV_CELL_M: f64 = 0.1;
/// Robot radius: a cell is navigable when nothing solid is within this distance of its centre, metres.
pub(crate) const ROBOT_RADIUS_M: f64 = 0.2;

/// Free space for the robot on the floor: `rows` along z, `cols` along x, cell (r, c) centred at
/// `((c + 0.5) * cell_m, (r + 0.5) * cell_m)` in world (x, z).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WalkableGrid {
    pub cell_m: f64,
    pub robot_radius_m: f64,
    pub rows: usize,
    pub cols: usize,
    /// Row-major, true = navigable.
    #[serde(skip)]
    pub free: Vec<bool>,
}

impl WalkableGrid {
    /// Builds the grid: walls and floor-standing furniture (below `OVERHEAD_CLEARANCE_M`) are obstacles,
    /// grown by the robot radius; the outside is not navigable.
    pub fn from_layout(layout: &Layout) -> Self {
        let cell = NAV_CELL_M;
        let cols = (layout.size_m[0] / cell).ceil() as usize;
        let rows = (layout.size_m[1] / cell).ceil() as usize;
        let mut obstacles: Vec<[f64; 4]> = layout
            .walls
            .iter()
            .filter(|w| w.min[1] < OVERHEAD_CLEARANCE_M)
            .map(|w| [w.min[0], w.min[2], w.max[0], w.max[2]])
            .collect();
        for o in &layout.objects {
            if o.on.is_none() && o.elevation_m < OVERHEAD_CLEARANCE_M {
                let f = o.footprint();
                obstacles.push([f.min[0], f.min[1], f.max[0], f.max[1]]);
            }
        }
        let r = ROBOT_RADIUS_M;
        let mut free = vec![true; rows * cols];
        for (i, f) in free.iter_mut().enumerate() {
            let x = ((i % cols) as f64 + 0.5) * cell;
            let z = ((i / cols) as f64 + 0.5) * cell;
            if x < r || z < r || x > layout.size_m[0] - r || z > layout.size_m[1] - r {
                *f = false;
            }
        }
        for ob in &obstacles {
            let c0 = (((ob[0] - r) / cell).floor().max(0.0)) as usize;
            let c1 = (((ob[2] + r) / cell).ceil() as usize).min(cols);
            let r0 = (((ob[1] - r) / cell).floor().max(0.0)) as usize;
            let r1 = (((ob[3] + r) / cell).ceil() as usize).min(rows);
            for row in r0..r1 {
                let z = (row as f64 + 0.5) * cell;
                for col in c0..c1 {
                    let x = (col as f64 + 0.5) * cell;
                    let dx = (ob[0] - x).max(0.0).max(x - ob[2]);
                    let dz = (ob[1] - z).max(0.0).max(z - ob[3]);
                    if dx * dx + dz * dz < r * r {
                        free[row * cols + col] = false;
                    }
                }
            }
        }
        WalkableGrid {
            cell_m: cell,
            robot_radius_m: r,
            rows,
            cols,
            free,
        }
    }

    /// The cell holding world (x, z), if inside the grid.
    pub fn cell_of(&self, x: f64, z: f64) -> Option<(usize, usize)> {
        if x < 0.0 || z < 0.0 {
            return None;
        }
        let (r, c) = ((z / self.cell_m) as usize, (x / self.cell_m) as usize);
        (r < self.rows && c < self.cols).then_some((r, c))
    }

    /// World (x, z) of a cell centre.
    pub fn center_of(&self, row: usize, col: usize) -> [f64; 2] {
        [
            (col as f64 + 0.5) * self.cell_m,
            (row as f64 + 0.5) * self.cell_m,
        ]
    }

    pub fn is_free(&self, row: usize, col: usize) -> bool {
        row < self.rows && col < self.cols && self.free[row * self.cols + col]
    }

    /// Cells reachable from `start` (4-connected), as a mask.
    pub(crate) fn reachable_from(&self, start: (usize, usize)) -> Vec<bool> {
        let mut seen = vec![false; self.free.len()];
        if !self.is_free(start.0, start.1) {
            return seen;
        }
        let mut queue = VecDeque::from([start]);
        seen[start.0 * self.cols + start.1] = true;
        while let Some((r, c)) = queue.pop_front() {
            let neighbours = [
                (r.wrapping_sub(1), c),
                (r + 1, c),
                (r, c.wrapping_sub(1)),
                (r, c + 1),
            ];
            for (nr, nc) in neighbours {
                if self.is_free(nr, nc) && !seen[nr * self.cols + nc] {
                    seen[nr * self.cols + nc] = true;
                    queue.push_back((nr, nc));
                }
            }
        }
        seen
    }

    /// The free cell nearest to world (x, z) (breadth-first over the grid).
    pub(crate) fn nearest_free(&self, x: f64, z: f64) -> Option<(usize, usize)> {
        let (r0, c0) = self.cell_of(
            x.clamp(0.0, self.cols as f64 * self.cell_m - 1e-6),
            z.clamp(0.0, self.rows as f64 * self.cell_m - 1e-6),
        )?;
        let mut best: Option<((usize, usize), f64)> = None;
        for r in 0..self.rows {
            for c in 0..self.cols {
                if self.free[r * self.cols + c] {
                    let d = (r as f64 - r0 as f64).powi(2) + (c as f64 - c0 as f64).powi(2);
                    if best.is_none_or(|(_, b)| d < b) {
                        best = Some(((r, c), d));
                    }
                }
            }
        }
        best.map(|(cell, _)| cell)
    }

    /// True when, from the hallway, both sides of every door and most (≥ 90 %) of every room's free floor can
    /// be reached.
    pub fn all_rooms_reachable(&self, layout: &Layout) -> bool {
        let Some(hall) = layout
            .rooms
            .iter()
            .find(|r| r.kind == super::layout::RoomKind::Hallway)
        else {
            return false;
        };
        let c = hall.rect.center();
        let Some(start) = self.nearest_free(c[0], c[1]) else {
            return false;
        };
        let seen = self.reachable_from(start);
        for door in &layout.doors {
            let c = door.rect.center();
            let offsets: [[f64; 2]; 2] = if door.along_x {
                [[0.0, -0.5], [0.0, 0.5]]
            } else {
                [[-0.5, 0.0], [0.5, 0.0]]
            };
            for o in offsets {
                match self.cell_of(c[0] + o[0], c[1] + o[1]) {
                    Some((r, cc)) if seen[r * self.cols + cc] => {}
                    _ => return false,
                }
            }
        }
        for room in &layout.rooms {
            let (mut free, mut reached) = (0usize, 0usize);
            for r in 0..self.rows {
                for cc in 0..self.cols {
                    let p = self.center_of(r, cc);
                    if room.rect.contains(p[0], p[1]) && self.free[r * self.cols + cc] {
                        free += 1;
                        reached += seen[r * self.cols + cc] as usize;
                    }
                }
            }
            if free == 0 || (reached as f64) < 0.9 * free as f64 {
                return false;
            }
        }
        true
    }

    /// Shortest 8-connected path of free cells (A*, no corner cutting), start and goal included
    /// ([`crate::core::grid_search`], exact priorities: the recorded walks depend on them).
    pub(crate) fn shortest_path(
        &self,
        start: (usize, usize),
        goal: (usize, usize),
    ) -> Option<Vec<(usize, usize)>> {
        if !self.is_free(start.0, start.1) || !self.is_free(goal.0, goal.1) {
            return None;
        }
        let cols = self.cols;
        let search = GridSearch {
            cells: self.free.len(),
            neighbours: |i: usize, push: &mut dyn FnMut(usize, f64)| {
                let (r, c) = (i / cols, i % cols);
                for (dr, dc) in MOVES_8 {
                    let (nr, nc) = (r as i64 + dr, c as i64 + dc);
                    if nr < 0 || nc < 0 {
                        continue;
                    }
                    let (nr, nc) = (nr as usize, nc as usize);
                    if !self.is_free(nr, nc) {
                        continue;
                    }
                    if dr != 0 && dc != 0 && (!self.is_free(r, nc) || !self.is_free(nr, c)) {
                        continue;
                    }
                    let step = if dr != 0 && dc != 0 {
                        std::f64::consts::SQRT_2
                    } else {
                        1.0
                    };
                    push(nr * cols + nc, step);
                }
            },
            improves: |new: f64, old: f64| new < old - 1e-12,
            priority: Priority::Exact,
        };
        let path = search.astar(start.0 * cols + start.1, goal.0 * cols + goal.1, |i| {
            octile_distance((i / cols, i % cols), goal)
        })?;
        Some(path.into_iter().map(|i| (i / cols, i % cols)).collect())
    }

    /// Rows as text, `#` blocked and `.` free (for `scene.json`).
    pub(crate) fn rows_text(&self) -> Vec<String> {
        (0..self.rows)
            .map(|r| {
                (0..self.cols)
                    .map(|c| {
                        if self.free[r * self.cols + c] {
                            '.'
                        } else {
                            '#'
                        }
                    })
                    .collect()
            })
            .collect()
    }
}
