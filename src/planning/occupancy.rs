//! Free, obstacle and unknown cells from the map's height statistics, clearance costs, and the grid search over them.

use serde::Serialize;

use crate::core::grid_search::{octile_distance, GridSearch, Priority, MOVES_8};
use crate::map::LatentMap;

/// What a cell is, for planning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CellState {
    /// Floor seen, no obstacle points.
    Free,
    /// Points between floor level and robot height.
    Obstacle,
    /// Nothing seen at floor or obstacle height.
    Unknown,
}

/// Occupancy thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OccupancyConfig {
    /// Robot radius, metres: entering a cell whose gap to an obstacle cell is below this costs
    /// `NEAR_OBSTACLE_COST` times the step (a cost, not a wall; the cell stays traversable).
    pub robot_radius_m: f64,
    /// A cell is an obstacle when at least this many of its depth points are between floor and robot height…
    pub min_obstacle_points: u32,
    /// …and they are at least this share of its floor + obstacle points.
    pub min_obstacle_share: f32,
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        OccupancyConfig {
            robot_radius_m: 0.2,
            min_obstacle_points: 5,
            min_obstacle_share: 0.1,
        }
    }
}

/// Extra cost factor of entering a cell closer than the robot radius to an obstacle. Clearance is a cost,
/// not a wall: at 0.25 m cells a hard 0.2 m margin closes doorways that run diagonally through the grid (the
/// map frame is the first camera's, not the building's).
pub(crate) const NEAR_OBSTACLE_COST: f64 = 4.0;

/// The planning grid of a map.
#[derive(Debug, Clone)]
pub struct Occupancy {
    pub size_cells: usize,
    pub cell_size_m: f64,
    pub state: Vec<CellState>,
    /// Free cells: paths only use these.
    pub traversable: Vec<bool>,
    /// Cells within the robot radius of an obstacle (costlier, see `NEAR_OBSTACLE_COST`).
    pub near_obstacle: Vec<bool>,
    pub config: OccupancyConfig,
}

impl Occupancy {
    /// Whether the straight segment between the centres of cells `from` and `to` (row-major indices) crosses
    /// no obstacle cell but `to`, those within `ignore_within_m` of it and those listed in `ignored` (the object
    /// looked at; sampled every quarter cell).
    pub(crate) fn line_of_sight(
        &self,
        from: usize,
        to: usize,
        ignore_within_m: f64,
        ignored: &[usize],
    ) -> bool {
        let s = self.size_cells;
        let (r0, q0) = ((from / s) as f64, (from % s) as f64);
        let (r1, q1) = ((to / s) as f64, (to % s) as f64);
        let len = (r1 - r0).hypot(q1 - q0);
        let steps = (len * 4.0).ceil() as usize;
        let ignore_cells = ignore_within_m / self.cell_size_m;
        (0..=steps).all(|k| {
            let t = k as f64 / steps.max(1) as f64;
            let (r, q) = (r0 + t * (r1 - r0), q0 + t * (q1 - q0));
            if (r1 - r).hypot(q1 - q) <= ignore_cells {
                return true;
            }
            let cell = r.round() as usize * s + q.round() as usize;
            self.state[cell] != CellState::Obstacle || cell == to || ignored.contains(&cell)
        })
    }

    /// Classifies every cell of `map` from its navigation statistics.
    pub fn from_map(map: &LatentMap, config: OccupancyConfig) -> Self {
        let s = map.grid.size_cells;
        let nav = &map.heights;
        let state: Vec<CellState> = (0..s * s)
            .map(|c| {
                let (f, o) = (nav.floor_count[c], nav.obstacle_count[c]);
                if o >= config.min_obstacle_points
                    && o as f32 >= config.min_obstacle_share * (f + o) as f32
                {
                    CellState::Obstacle
                } else if f > 0 {
                    CellState::Free
                } else {
                    CellState::Unknown
                }
            })
            .collect();
        let radius = config.robot_radius_m / map.grid.cell_size_m;
        let reach = radius.ceil() as i64;
        let traversable: Vec<bool> = state.iter().map(|c| *c == CellState::Free).collect();
        let mut near_obstacle = vec![false; s * s];
        for (c, st) in state.iter().enumerate() {
            if *st != CellState::Obstacle {
                continue;
            }
            let (r, q) = ((c / s) as i64, (c % s) as i64);
            for dr in -reach..=reach {
                for dq in -reach..=reach {
                    // Cell-to-cell gap (edge distance), so a 0.2 m radius blocks the 8 neighbours at 0.25 m cells.
                    let gap = ((dr.abs() - 1).max(0) as f64).hypot((dq.abs() - 1).max(0) as f64);
                    let (rr, qq) = (r + dr, q + dq);
                    if gap < radius && rr >= 0 && qq >= 0 && (rr as usize) < s && (qq as usize) < s
                    {
                        near_obstacle[rr as usize * s + qq as usize] = true;
                    }
                }
            }
        }
        Occupancy {
            size_cells: s,
            cell_size_m: map.grid.cell_size_m,
            state,
            traversable,
            near_obstacle,
            config,
        }
    }

    fn neighbours(&self, cell: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let s = self.size_cells as i64;
        let (r, q) = ((cell as i64) / s, (cell as i64) % s);
        MOVES_8.iter().filter_map(move |&(dr, dq)| {
            let (rr, qq) = (r + dr, q + dq);
            if rr < 0 || qq < 0 || rr >= s || qq >= s {
                return None;
            }
            let n = (rr * s + qq) as usize;
            if !self.traversable[n] {
                return None;
            }
            // No corner cutting: a diagonal step may not touch an obstacle cell.
            if dr != 0
                && dq != 0
                && (self.state[(r * s + qq) as usize] == CellState::Obstacle
                    || self.state[(rr * s + q) as usize] == CellState::Obstacle)
            {
                return None;
            }
            let step = if dr != 0 && dq != 0 {
                std::f64::consts::SQRT_2
            } else {
                1.0
            };
            Some((
                n,
                if self.near_obstacle[n] {
                    step * NEAR_OBSTACLE_COST
                } else {
                    step
                },
            ))
        })
    }

    /// The grid search over this occupancy's moves ([`Occupancy::neighbours`]), priorities in millicells.
    #[allow(clippy::type_complexity)] // two closures: the moves and the improvement test
    fn search(
        &self,
    ) -> GridSearch<impl Fn(usize, &mut dyn FnMut(usize, f64)) + '_, impl Fn(f64, f64) -> bool>
    {
        GridSearch {
            cells: self.traversable.len(),
            neighbours: move |c: usize, push: &mut dyn FnMut(usize, f64)| {
                for (nb, step) in self.neighbours(c) {
                    push(nb, step);
                }
            },
            improves: |new: f64, old: f64| new + 1e-9 < old,
            priority: Priority::Millicells,
        }
    }

    /// Path cost (cells, with the clearance penalty) from `start` to every cell (infinite where unreachable):
    /// Dijkstra over the same moves as [`Occupancy::shortest_path`].
    pub(crate) fn costs_from(&self, start: usize) -> Vec<f64> {
        if !self.traversable.get(start).copied().unwrap_or(false) {
            return vec![f64::INFINITY; self.traversable.len()];
        }
        self.search().costs_from(start)
    }

    /// The traversable cell nearest `cell` (Euclidean, in cells) among those `allowed`.
    pub fn nearest(&self, cell: usize, allowed: &[bool]) -> Option<usize> {
        let s = self.size_cells;
        let (r, q) = ((cell / s) as f64, (cell % s) as f64);
        (0..s * s).filter(|&c| allowed[c]).min_by(|&a, &b| {
            let da = ((a / s) as f64 - r).hypot((a % s) as f64 - q);
            let db = ((b / s) as f64 - r).hypot((b % s) as f64 - q);
            da.total_cmp(&db).then(a.cmp(&b))
        })
    }

    /// Shortest 8-connected path (cells, start first) by A* with the octile heuristic; None if unreachable.
    pub(crate) fn shortest_path(&self, start: usize, goal: usize) -> Option<Vec<usize>> {
        let n = self.traversable.len();
        if start >= n || goal >= n || !self.traversable[start] || !self.traversable[goal] {
            return None;
        }
        let s = self.size_cells;
        self.search().astar(start, goal, |c| {
            octile_distance((c / s, c % s), (goal / s, goal % s))
        })
    }
}
