//! Paths on the map: the start, where a path may end, the planned path and camera poses along it.

use serde::Serialize;

use super::*;
use crate::core::geometry::pose::{yaw_pose, Pose};
use crate::map::LatentMap;
use crate::{Error, Result};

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
    /// The best view of the object from the path's end (`ViewPlanner::best_view`), planned whether or not
    /// the end was chosen by it.
    pub end_view: PlannedView,
}

/// Why no path was found.
pub(super) fn unreachable(msg: String) -> Error {
    Error::Unreachable(msg)
}

/// How far from the goal cell a path should stop, metres: close enough to count as reached (< 1 m), far
/// enough to see the object rather than stand in it.
pub(crate) const STANDOFF_M: f64 = 0.75;

/// Distances from the object's centre a path end should keep to frame the object, metres: the camera at
/// 1.25 m looks down at it within the 90° field of view without standing over it.
pub(crate) const VIEWING_DISTANCE_M: (f64, f64) = (0.75, 1.75);

/// Without object cells on the map, obstacle cells this close to the goal are taken for the object itself and do
/// not block the line of sight, metres.
pub(crate) const SIGHT_IGNORE_M: f64 = 0.6;

/// The cell (row-major index) a path from the map-frame position `start_m` (metres) starts in: the traversable
/// cell nearest it. Errors when `start_m` is outside the map or the map has no traversable cell.
pub(crate) fn start_cell(
    map: &LatentMap,
    occupancy: &Occupancy,
    start_m: (f64, f64),
) -> Result<usize> {
    let s = occupancy.size_cells;
    let (r, q) = map
        .grid
        .cell_of(start_m.0 as f32, start_m.1 as f32)
        .ok_or_else(|| {
            unreachable(format!(
                "the start ({:.2}, {:.2}) m is outside the map",
                start_m.0, start_m.1
            ))
        })?;
    occupancy
        .nearest(r * s + q, &occupancy.traversable)
        .ok_or_else(|| unreachable("the map has no traversable cell".into()))
}

/// Where a search starts, map frame (x, z) metres: `from` (a `camera_to_map` pose) when given, else the robot's
/// last pose on the map (its last frame) — the one place this is decided, for `go`, `ask`, `query` and `eval`.
/// A map without frames and no `from` is [`Error::MapHasNoFrames`].
///
/// ```
/// use lernr::{start_position_m, Error, GridSpec, HeightConfig, LatentMap, Pose};
/// let mut map = LatentMap::new(GridSpec::default(), 32, Pose::identity(), HeightConfig::default()).unwrap();
/// assert!(matches!(start_position_m(&map, None), Err(Error::MapHasNoFrames)));
/// let mut robot = Pose::identity();
/// robot[(0, 3)] = 1.5; // x
/// robot[(2, 3)] = -2.0; // z
/// map.frame_poses.push(robot);
/// assert_eq!(start_position_m(&map, None).unwrap(), (1.5, -2.0)); // the last frame
/// let mut elsewhere = Pose::identity();
/// elsewhere[(0, 3)] = 0.25;
/// assert_eq!(start_position_m(&map, Some(&elsewhere)).unwrap(), (0.25, 0.0));
/// ```
pub fn start_position_m(map: &LatentMap, from: Option<&Pose>) -> Result<(f64, f64)> {
    let pose = match from {
        Some(p) => p,
        None => map.frame_poses.last().ok_or(Error::MapHasNoFrames)?,
    };
    Ok((pose[(0, 3)], pose[(2, 3)]))
}

/// Farthest a path may end from its goal cell, metres (the issue's "reach within 1 m of the goal").
pub(crate) const END_WITHIN_M: f64 = 1.0;

/// The cells (row-major indices) [`plan_path`] may end in: reachable from `start` (a cell index, see
/// [`start_cell`]) and less than [`END_WITHIN_M`] from `goal_cell`.
pub(crate) fn end_candidates(
    occupancy: &Occupancy,
    start: usize,
    goal_cell: (usize, usize),
) -> Vec<usize> {
    allowed_ends(occupancy, &occupancy.costs_from(start), goal_cell)
        .iter()
        .enumerate()
        .filter_map(|(c, &allowed)| allowed.then_some(c))
        .collect()
}

/// Per cell: whether a path may end there — reachable (`costs` from the start finite) and less than
/// [`END_WITHIN_M`] from `goal_cell`.
pub(super) fn allowed_ends(
    occupancy: &Occupancy,
    costs: &[f64],
    goal_cell: (usize, usize),
) -> Vec<bool> {
    costs
        .iter()
        .enumerate()
        .map(|(c, cost)| {
            cost.is_finite() && goal_distance_m(occupancy, c, goal_cell) < END_WITHIN_M
        })
        .collect()
}

/// Distance between the centres of cell `c` (row-major index) and `goal_cell`, metres.
pub(super) fn goal_distance_m(occupancy: &Occupancy, c: usize, goal_cell: (usize, usize)) -> f64 {
    let s = occupancy.size_cells;
    ((c / s) as f64 - goal_cell.0 as f64).hypot((c % s) as f64 - goal_cell.1 as f64)
        * occupancy.cell_size_m
}

/// Plans from a map-frame position to a free cell reachable from it near `goal_cell`: among the cells between
/// [`STANDOFF_M`] − 0.25 m and 1 m from the goal (else any within 1 m) the one nearest `object`'s centre (a
/// small object fills the view only from close by; ties: the cheapest to reach), preferring cells
/// with a line of sight to `object`'s centre past obstacles other than the object
/// ([`Occupancy::line_of_sight`]) and, first, those also at a [`VIEWING_DISTANCE_M`] from it; else the
/// reachable cell nearest the goal. With `view_planning` and object cells, only the ends whose best
/// [`ViewPlanner`] view is within [`VIEW_COVERAGE_SLACK`] of the best end's are considered (where the map shows
/// the object filling the middle of the view: in front of a TV's face rather than beside it, close to a small
/// plant). The start snaps to the nearest free cell.
pub(crate) fn plan_path(
    map: &LatentMap,
    occupancy: &Occupancy,
    start_m: (f64, f64),
    goal_cell: (usize, usize),
    object: &ObjectEstimate,
    view_planning: bool,
) -> Result<PlannedPath> {
    let s = occupancy.size_cells;
    let start = start_cell(map, occupancy, start_m)?;
    let costs = occupancy.costs_from(start);
    let reachable: Vec<bool> = costs.iter().map(|c| c.is_finite()).collect();
    let allowed = allowed_ends(occupancy, &costs, goal_cell);
    let goal = goal_cell.0 * s + goal_cell.1;
    let dist_m = |c: usize| goal_distance_m(occupancy, c, goal_cell);
    let target = object.centre_cell.0 * s + object.centre_cell.1;
    let ignored: Vec<usize> = object.cells.iter().map(|&(r, q)| r * s + q).collect();
    let ignore_within_m = if ignored.is_empty() {
        SIGHT_IGNORE_M
    } else {
        0.0
    };
    let to_object_m = |c: usize| {
        let (x, z) = map.grid.cell_center_m(c / s, c % s);
        (x - object.centre_m.0).hypot(z - object.centre_m.1)
    };
    let viewing_m =
        |c: usize| (VIEWING_DISTANCE_M.0..=VIEWING_DISTANCE_M.1).contains(&to_object_m(c));
    // With view planning, only the ends whose predicted view of the object is within VIEW_COVERAGE_SLACK of
    // the best one's.
    let planner = ViewPlanner::new(map, occupancy, object);
    let view_from = |c: usize| planner.best_view(map.grid.cell_center_m(c / s, c % s));
    let mut views: Vec<Option<PlannedView>> = vec![None; s * s];
    let mut eligible = vec![true; s * s];
    if view_planning && !object.aim_cells.is_empty() {
        for c in (0..s * s).filter(|&c| allowed[c]) {
            views[c] = Some(view_from(c));
        }
        let coverage = |c: usize| views[c].map_or(0.0, |v| v.coverage);
        let best = (0..s * s).map(coverage).fold(0.0, f64::max);
        if best > 0.0 {
            eligible = (0..s * s)
                .map(|c| coverage(c) >= best - VIEW_COVERAGE_SLACK)
                .collect();
        }
    }
    // Nearest the object first (a small object fills the view only from close by), then the cheapest.
    let closest = |lo: f64, sight: bool, viewing: bool| {
        (0..s * s)
            .filter(|&c| allowed[c] && eligible[c] && dist_m(c) >= lo)
            .filter(|&c| !viewing || viewing_m(c))
            .filter(|&c| !sight || occupancy.line_of_sight(c, target, ignore_within_m, &ignored))
            .min_by(|&a, &b| {
                to_object_m(a)
                    .total_cmp(&to_object_m(b))
                    .then(costs[a].total_cmp(&costs[b]))
                    .then(a.cmp(&b))
            })
    };
    let end = closest(STANDOFF_M - 0.25, true, true)
        .or_else(|| closest(STANDOFF_M - 0.25, true, false))
        .or_else(|| closest(STANDOFF_M - 0.25, false, false))
        .or_else(|| closest(0.0, true, false))
        .or_else(|| closest(0.0, false, false))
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
    let (points_m, length_m) = polyline_m(map, &cells);
    let (er, eq) = (end / s, end % s);
    let end_to_goal_m = ((er as f64 - goal_cell.0 as f64).hypot(eq as f64 - goal_cell.1 as f64))
        * map.grid.cell_size_m;
    Ok(PlannedPath {
        cells: cells.iter().map(|&c| (c / s, c % s)).collect(),
        points_m,
        length_m,
        end_cell: (er, eq),
        end_to_goal_m,
        end_view: views[end].unwrap_or_else(|| view_from(end)),
    })
}

/// Camera poses (`camera_to_map`) every `step_m` along a polyline at camera height `height_m` above the
/// floor (the map frame's origin is the first camera, so the floor is at `-height_m`; cameras at y = 0),
/// each facing along the path; the last keeps the final direction. Always includes both ends.
pub(crate) fn poses_along(points_m: &[(f64, f64)], step_m: f64) -> Vec<Pose> {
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

/// The centres of `cells` (row-major indices), map frame `(x, z)` metres, and the length of the polyline through them.
fn polyline_m(map: &LatentMap, cells: &[usize]) -> (Vec<(f64, f64)>, f64) {
    let s = map.grid.size_cells;
    let points_m: Vec<(f64, f64)> = cells
        .iter()
        .map(|&c| map.grid.cell_center_m(c / s, c % s))
        .collect();
    let length_m = points_m
        .windows(2)
        .map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1))
        .sum();
    (points_m, length_m)
}

/// A path to a chosen cell (not a standoff from an object): what a viewer draws when someone clicks a spot.
#[derive(Debug, Clone, Serialize)]
pub struct Route {
    /// Cells `(row, column)` from the start's cell to the goal cell.
    pub cells: Vec<(usize, usize)>,
    /// Cell centres, map frame `(x, z)` metres.
    pub points_m: Vec<(f64, f64)>,
    /// Length of the polyline through `points_m`, metres.
    pub length_m: f64,
}

/// The shortest path over `occupancy` from the traversable cell nearest `start_m` (map frame, metres) to
/// `goal_cell` itself. [`Error::Unreachable`] says why there is none: the goal outside the grid, unobserved, an
/// obstacle, or not connected to the start by free cells.
pub fn route_to_cell(
    map: &LatentMap,
    occupancy: &Occupancy,
    start_m: (f64, f64),
    goal_cell: (usize, usize),
) -> Result<Route> {
    let s = occupancy.size_cells;
    let (gr, gq) = goal_cell;
    if gr >= s || gq >= s {
        return Err(unreachable(format!(
            "cell ({gr}, {gq}) is outside the {s} x {s} grid"
        )));
    }
    let goal = gr * s + gq;
    match occupancy.state[goal] {
        CellState::Unknown => {
            return Err(unreachable(format!(
                "cell ({gr}, {gq}) was never observed: its occupancy is unknown"
            )))
        }
        CellState::Obstacle => {
            return Err(unreachable(format!("cell ({gr}, {gq}) is an obstacle")))
        }
        CellState::Free => {}
    }
    let start = start_cell(map, occupancy, start_m)?;
    let cells = occupancy.shortest_path(start, goal).ok_or_else(|| {
        unreachable(format!(
            "cell ({gr}, {gq}) is not connected to the start cell ({}, {}) by free cells",
            start / s,
            start % s
        ))
    })?;
    let (points_m, length_m) = polyline_m(map, &cells);
    Ok(Route {
        cells: cells.iter().map(|&c| (c / s, c % s)).collect(),
        points_m,
        length_m,
    })
}
