//! Navigation on a built map: free, obstacle and unknown cells from the per-cell height statistics
//! ([`crate::map::NavStats`]), clearance for the robot's radius, 8-connected A* and camera poses along a path.
//!
//! Conventions: cells `(row, column)` of the map grid (rows ↔ map x, columns ↔ map z, see
//! [`crate::geometry::GridSpec`]); positions in the map frame, metres; yaw as lernr's (the camera looks along
//! `(-sin yaw, 0, -cos yaw)`).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use serde::Serialize;

use crate::geometry::pose::{yaw_pose, Pose};
use crate::map::LatentMap;
use crate::{Error, Result};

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
    /// Robot radius, metres: cells closer than this to an obstacle cell are not traversable.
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
pub const NEAR_OBSTACLE_COST: f64 = 4.0;

/// The planning grid of a map.
#[derive(Debug, Clone)]
pub struct Occupancy {
    pub size_cells: usize,
    pub cell_size_m: f64,
    pub state: Vec<CellState>,
    /// Free cells: paths only use these.
    pub traversable: Vec<bool>,
    /// Cells within the robot radius of an obstacle (costlier, see [`NEAR_OBSTACLE_COST`]).
    pub near_obstacle: Vec<bool>,
    pub config: OccupancyConfig,
}

impl Occupancy {
    /// Whether the straight segment between the centres of cells `from` and `to` (row-major indices) crosses
    /// no obstacle cell farther than `ignore_within_m` from `to` (sampled every quarter cell).
    pub fn line_of_sight(&self, from: usize, to: usize, ignore_within_m: f64) -> bool {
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
            self.state[cell] != CellState::Obstacle
        })
    }

    /// Classifies every cell of `map` from its navigation statistics.
    pub fn from_map(map: &LatentMap, config: OccupancyConfig) -> Self {
        let s = map.grid.size_cells;
        let nav = &map.nav;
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
        const STEPS: [(i64, i64); 8] = [
            (-1, 0),
            (1, 0),
            (0, -1),
            (0, 1),
            (-1, -1),
            (-1, 1),
            (1, -1),
            (1, 1),
        ];
        STEPS.iter().filter_map(move |&(dr, dq)| {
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

    /// Path cost (cells, with the clearance penalty) from `start` to every cell (infinite where unreachable):
    /// Dijkstra over the same moves as [`Occupancy::shortest_path`].
    pub fn costs_from(&self, start: usize) -> Vec<f64> {
        let n = self.traversable.len();
        let mut cost = vec![f64::INFINITY; n];
        if !self.traversable.get(start).copied().unwrap_or(false) {
            return cost;
        }
        let key = |f: f64| (f * 1000.0).round() as u64;
        let mut open = BinaryHeap::new();
        cost[start] = 0.0;
        open.push(Reverse((0u64, start)));
        while let Some(Reverse((k, c))) = open.pop() {
            if k > key(cost[c]) {
                continue;
            }
            for (nb, step) in self.neighbours(c) {
                let g = cost[c] + step;
                if g + 1e-9 < cost[nb] {
                    cost[nb] = g;
                    open.push(Reverse((key(g), nb)));
                }
            }
        }
        cost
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
    pub fn shortest_path(&self, start: usize, goal: usize) -> Option<Vec<usize>> {
        let n = self.traversable.len();
        if start >= n || goal >= n || !self.traversable[start] || !self.traversable[goal] {
            return None;
        }
        let s = self.size_cells;
        let h = |c: usize| {
            let (dr, dq) = (
                ((c / s) as f64 - (goal / s) as f64).abs(),
                ((c % s) as f64 - (goal % s) as f64).abs(),
            );
            dr.max(dq) + (std::f64::consts::SQRT_2 - 1.0) * dr.min(dq)
        };
        let mut best = vec![f64::INFINITY; n];
        let mut parent = vec![usize::MAX; n];
        let mut open = BinaryHeap::new();
        best[start] = 0.0;
        // Keys in millicells keep the heap ordering total and deterministic.
        let key = |f: f64| (f * 1000.0).round() as u64;
        open.push(Reverse((key(h(start)), start)));
        while let Some(Reverse((_, c))) = open.pop() {
            if c == goal {
                let mut path = vec![goal];
                let mut k = goal;
                while k != start {
                    k = parent[k];
                    path.push(k);
                }
                path.reverse();
                return Some(path);
            }
            for (nb, cost) in self.neighbours(c) {
                let g = best[c] + cost;
                if g + 1e-9 < best[nb] {
                    best[nb] = g;
                    parent[nb] = c;
                    open.push(Reverse((key(g + h(nb)), nb)));
                }
            }
        }
        None
    }
}

/// A planned path in the map frame.
#[derive(Debug, Clone, Serialize)]
pub struct PlannedPath {
    /// Cells from start to end.
    pub cells: Vec<(usize, usize)>,
    /// Cell centres, map frame `(x, z)` metres.
    pub points_m: Vec<(f64, f64)>,
    pub length_m: f64,
    /// The cell the path ends in (the traversable cell nearest the goal that the start reaches).
    pub end_cell: (usize, usize),
    /// Distance from the path's end to the goal cell, metres.
    pub end_to_goal_m: f64,
}

/// Why no path was found.
fn unreachable(msg: String) -> Error {
    Error::InvalidArgument(msg)
}

/// How far from the goal cell a path should stop, metres: close enough to count as reached (< 1 m), far
/// enough to see the object rather than stand in it.
pub const STANDOFF_M: f64 = 0.75;

/// Obstacle cells this close to the goal are the object itself and do not block the line of sight, metres.
pub const SIGHT_IGNORE_M: f64 = 0.6;

/// Plans from a map-frame position to a free cell reachable from it near `goal_cell`: among the cells between
/// [`STANDOFF_M`] − 0.25 m and 1 m from the goal (else any within 1 m) the cheapest to reach, preferring cells
/// with a line of sight to the goal ([`Occupancy::line_of_sight`]), else the reachable cell nearest the goal.
/// The start snaps to the nearest free cell.
pub fn plan_path(
    map: &LatentMap,
    occupancy: &Occupancy,
    start_m: (f64, f64),
    goal_cell: (usize, usize),
) -> Result<PlannedPath> {
    let s = occupancy.size_cells;
    let start = map
        .grid
        .cell_of(start_m.0 as f32, start_m.1 as f32)
        .ok_or_else(|| {
            unreachable(format!(
                "the start ({:.2}, {:.2}) m is outside the map",
                start_m.0, start_m.1
            ))
        })?;
    let start = start.0 * s + start.1;
    let start = occupancy
        .nearest(start, &occupancy.traversable)
        .ok_or_else(|| unreachable("the map has no traversable cell".into()))?;
    let costs = occupancy.costs_from(start);
    let reachable: Vec<bool> = costs.iter().map(|c| c.is_finite()).collect();
    let goal = goal_cell.0 * s + goal_cell.1;
    let cell_m = occupancy.cell_size_m;
    let dist_m = |c: usize| {
        ((c / s) as f64 - goal_cell.0 as f64).hypot((c % s) as f64 - goal_cell.1 as f64) * cell_m
    };
    let cheapest = |lo: f64, sight: bool| {
        (0..s * s)
            .filter(|&c| reachable[c] && dist_m(c) >= lo && dist_m(c) < 1.0)
            .filter(|&c| !sight || occupancy.line_of_sight(c, goal, SIGHT_IGNORE_M))
            .min_by(|&a, &b| costs[a].total_cmp(&costs[b]).then(a.cmp(&b)))
    };
    let end = cheapest(STANDOFF_M - 0.25, true)
        .or_else(|| cheapest(STANDOFF_M - 0.25, false))
        .or_else(|| cheapest(0.0, true))
        .or_else(|| cheapest(0.0, false))
        .or_else(|| occupancy.nearest(goal, &reachable))
        .ok_or_else(|| unreachable("no cell is reachable from the start".into()))?;
    tracing::info!(
        "planning: start cell {:?}, goal cell {:?}, {} cells reachable, path end {:?}",
        (start / s, start % s),
        goal_cell,
        reachable.iter().filter(|r| **r).count(),
        (end / s, end % s)
    );
    let cells = occupancy
        .shortest_path(start, end)
        .ok_or_else(|| unreachable("no path from the start to the goal".into()))?;
    let points_m: Vec<(f64, f64)> = cells
        .iter()
        .map(|&c| map.grid.cell_center_m(c / s, c % s))
        .collect();
    let length_m = points_m
        .windows(2)
        .map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1))
        .sum();
    let (er, eq) = (end / s, end % s);
    let end_to_goal_m = ((er as f64 - goal_cell.0 as f64).hypot(eq as f64 - goal_cell.1 as f64))
        * map.grid.cell_size_m;
    Ok(PlannedPath {
        cells: cells.iter().map(|&c| (c / s, c % s)).collect(),
        points_m,
        length_m,
        end_cell: (er, eq),
        end_to_goal_m,
    })
}

/// Camera poses (`camera_to_map`) every `step_m` along a polyline at camera height `height_m` above the
/// floor (the map frame's origin is the first camera, so the floor is at `-height_m`; cameras at y = 0),
/// each facing along the path; the last keeps the final direction. Always includes both ends.
pub fn poses_along(points_m: &[(f64, f64)], step_m: f64) -> Vec<Pose> {
    if points_m.is_empty() {
        return Vec::new();
    }
    let yaw_of = |a: (f64, f64), b: (f64, f64)| (-(b.0 - a.0)).atan2(-(b.1 - a.1));
    if points_m.len() == 1 {
        return vec![yaw_pose(points_m[0].0, 0.0, points_m[0].1, 0.0)];
    }
    let mut out = Vec::new();
    let mut carried = 0.0; // distance along the current segment where the next sample falls
    for w in points_m.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = (b.0 - a.0).hypot(b.1 - a.1);
        if len < 1e-9 {
            continue;
        }
        let yaw = yaw_of(a, b);
        let mut t = carried;
        while t < len - 1e-9 {
            let f = t / len;
            out.push(yaw_pose(
                a.0 + f * (b.0 - a.0),
                0.0,
                a.1 + f * (b.1 - a.1),
                yaw,
            ));
            t += step_m;
        }
        carried = t - len;
    }
    let n = points_m.len();
    let yaw = yaw_of(points_m[n - 2], points_m[n - 1]);
    out.push(yaw_pose(points_m[n - 1].0, 0.0, points_m[n - 1].1, yaw));
    out
}

/// Top-down picture of the occupancy (free light, obstacles dark, unknown grey) with a path (blue), its
/// start (green) and end (red) and an optional robot position (orange), `px` pixels per cell, cropped to
/// the known cells.
pub fn occupancy_picture(
    occupancy: &Occupancy,
    path: Option<&PlannedPath>,
    robot: Option<(usize, usize)>,
    px: u32,
) -> image::RgbImage {
    let s = occupancy.size_cells;
    let known: Vec<usize> = (0..s * s)
        .filter(|&c| occupancy.state[c] != CellState::Unknown)
        .collect();
    let (mut r0, mut r1, mut q0, mut q1) = (0, s - 1, 0, s - 1);
    if !known.is_empty() {
        r0 = known
            .iter()
            .map(|c| c / s)
            .min()
            .unwrap_or(0)
            .saturating_sub(2);
        r1 = (known.iter().map(|c| c / s).max().unwrap_or(s - 1) + 2).min(s - 1);
        q0 = known
            .iter()
            .map(|c| c % s)
            .min()
            .unwrap_or(0)
            .saturating_sub(2);
        q1 = (known.iter().map(|c| c % s).max().unwrap_or(s - 1) + 2).min(s - 1);
    }
    let (w, h) = ((r1 - r0 + 1) as u32 * px, (q1 - q0 + 1) as u32 * px);
    let mut img = image::RgbImage::new(w, h);
    let fill = |img: &mut image::RgbImage, r: usize, q: usize, c: [u8; 3], inset: u32| {
        if r < r0 || r > r1 || q < q0 || q > q1 {
            return;
        }
        for dy in inset..px - inset {
            for dx in inset..px - inset {
                img.put_pixel(
                    (r - r0) as u32 * px + dx,
                    (q - q0) as u32 * px + dy,
                    image::Rgb(c),
                );
            }
        }
    };
    for c in 0..s * s {
        let colour = match (occupancy.state[c], occupancy.near_obstacle[c]) {
            (CellState::Free, false) => [235, 235, 225],
            (CellState::Free, true) => [200, 200, 190],
            (CellState::Obstacle, _) => [60, 60, 70],
            (CellState::Unknown, _) => [130, 130, 130],
        };
        fill(&mut img, c / s, c % s, colour, 0);
    }
    if let Some(p) = path {
        for &(r, q) in &p.cells {
            fill(&mut img, r, q, [40, 110, 230], px / 4);
        }
        if let (Some(&(r, q)), Some(&(er, eq))) = (p.cells.first(), p.cells.last()) {
            fill(&mut img, r, q, [30, 170, 60], 0);
            fill(&mut img, er, eq, [220, 40, 40], 0);
        }
    }
    if let Some((r, q)) = robot {
        fill(&mut img, r, q, [255, 150, 0], 0);
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(rows: &[&str]) -> Occupancy {
        let s = rows.len();
        let state: Vec<CellState> = rows
            .iter()
            .flat_map(|r| {
                r.chars().map(|c| match c {
                    '#' => CellState::Obstacle,
                    '?' => CellState::Unknown,
                    _ => CellState::Free,
                })
            })
            .collect();
        Occupancy {
            size_cells: s,
            cell_size_m: 0.25,
            traversable: state.iter().map(|c| *c == CellState::Free).collect(),
            near_obstacle: vec![false; s * s],
            state,
            config: OccupancyConfig::default(),
        }
    }

    #[test]
    fn astar_goes_around_a_wall_without_cutting_corners() {
        let occ = grid(&[".....", ".###.", ".#...", ".#.#.", "....."]);
        let s = 5;
        let path = occ.shortest_path(2 * s + 2, 0).unwrap();
        assert_eq!(path.first(), Some(&(2 * s + 2)));
        assert_eq!(path.last(), Some(&0));
        assert!(path.iter().all(|&c| occ.traversable[c]));
        for w in path.windows(2) {
            let (a, b) = (w[0], w[1]);
            let (dr, dq) = (
                (a / s) as i64 - (b / s) as i64,
                (a % s) as i64 - (b % s) as i64,
            );
            assert!(dr.abs() <= 1 && dq.abs() <= 1);
            if dr != 0 && dq != 0 {
                assert!(occ.state[(a / s) * s + b % s] != CellState::Obstacle);
                assert!(occ.state[(b / s) * s + a % s] != CellState::Obstacle);
            }
        }
        // (2,2) → (2,3)/(2,4) → up the right side → along the top: 2 + 3 + 4 moves (some diagonal).
        assert!(path.len() <= 10, "{path:?}");
    }

    #[test]
    fn line_of_sight_is_blocked_by_walls_but_not_by_the_object_itself() {
        // 7 × 7 cells of 0.25 m; a wall in column 3 rows 0–4, the object at (6, 6) (rows 5–6, cols 5–6).
        let occ = grid(&[
            "...#...", "...#...", "...#...", "...#...", "...#...", ".....##", ".....##",
        ]);
        let s = 7;
        // Across the wall: blocked.
        assert!(!occ.line_of_sight(2 * s, 2 * s + 6, 0.6));
        // Along row 6 towards the object: its own cells within 0.6 m of the goal do not count.
        assert!(occ.line_of_sight(6 * s, 6 * s + 6, 0.6));
        // With nothing ignored the object's first cell blocks.
        assert!(!occ.line_of_sight(6 * s, 6 * s + 6, 0.0));
    }

    #[test]
    fn walled_in_goal_is_unreachable() {
        let occ = grid(&["..#..", "..#..", "###..", ".....", "....."]);
        let costs = occ.costs_from(0);
        assert!(costs[4].is_infinite() && costs[24].is_infinite());
        assert!(occ.shortest_path(0, 24).is_none());
    }

    #[test]
    fn poses_every_step_facing_along_the_path() {
        let poses = poses_along(&[(0.0, 0.0), (0.0, -1.0)], 0.25);
        assert_eq!(poses.len(), 5);
        for (i, p) in poses.iter().enumerate() {
            assert!((p[(2, 3)] + 0.25 * i as f64).abs() < 1e-9);
            // Facing -z: yaw 0, the camera's -z axis is world -z.
            assert!((p[(2, 2)] - 1.0).abs() < 1e-9);
        }
    }
}
