//! Navigation on a built map: free, obstacle and unknown cells from the per-cell height statistics
//! ([`crate::map::HeightStats`]), clearance for the robot's radius, 8-connected A* and camera poses along a path.
//!
//! Conventions: cells `(row, column)` of the map grid (rows ↔ map x, columns ↔ map z, see
//! [`crate::core::geometry::GridSpec`]); positions in the map frame, metres; yaw as lernr's (the camera looks along
//! `(-sin yaw, 0, -cos yaw)`).

use serde::Serialize;

use crate::core::geometry::pose::{yaw_pose, Pose};
use crate::core::grid_search::{octile_distance, GridSearch, Priority, MOVES_8};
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
    /// Robot radius, metres: entering a cell whose gap to an obstacle cell is below this costs
    /// [`NEAR_OBSTACLE_COST`] times the step (a cost, not a wall; the cell stays traversable).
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
    /// no obstacle cell but `to`, those within `ignore_within_m` of it and those listed in `ignored` (the object
    /// looked at; sampled every quarter cell).
    pub fn line_of_sight(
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
    pub fn costs_from(&self, start: usize) -> Vec<f64> {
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
    pub fn shortest_path(&self, start: usize, goal: usize) -> Option<Vec<usize>> {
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

/// Obstacle cells within this distance of the goal cell are searched for the object it stands for, metres
/// (a goal counts as found within 1 m of the object).
pub const OBJECT_SEARCH_RADIUS_M: f64 = 1.25;

/// The view aims at the object's cells within this distance of its best-scoring part, metres.
pub const AIM_REGION_M: f64 = 0.75;

/// The peak's neighbourhood score is discounted by a Gaussian of its distance to the goal cell with this
/// scale, metres: the goal cell is the query's best evidence of where the object is.
pub const PEAK_DISTANCE_SCALE_M: f64 = 0.75;

/// Obstacle cells whose top comes this close to robot height (the top of the obstacle band) are walls or tall
/// furniture, not an object to look at, metres. Small: a TV on its stand reaches 1.44 m.
pub const WALL_TOP_MARGIN_M: f64 = 0.03;

/// The view aims this far below the object's top (but not below its middle), metres: at the seat of a chair,
/// the mattress of a bed, the screen of a TV.
pub const AIM_BELOW_TOP_M: f64 = 0.2;

/// Height above the floor the view aims at when the map shows no object near the goal, metres.
pub const DEFAULT_AIM_HEIGHT_M: f64 = 0.5;

/// Where the object behind a goal cell is, from the map's occupancy, obstacle tops and the query's scores.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectEstimate {
    /// The object's obstacle cells `(row, column)`: among the non-wall obstacle cells within
    /// [`OBJECT_SEARCH_RADIUS_M`] of the goal, the 8-connected group of the peak (the cell whose 3 × 3
    /// neighbourhood of such cells scores most). Empty when there is none; the goal cell then stands in.
    pub cells: Vec<(usize, usize)>,
    /// The part of `cells` the view aims at: those within [`AIM_REGION_M`] of the peak, each with its query
    /// score relative to the highest of them (in (0, 1]).
    pub aim_cells: Vec<((usize, usize), f64)>,
    /// Score-weighted centroid of the `aim_cells`, map frame `(x, z)`, metres.
    pub centre_m: (f64, f64),
    /// The cell holding `centre_m`.
    pub centre_cell: (usize, usize),
    /// Top of the object above the floor, metres: the mean of those cells' score-weighted mean obstacle top
    /// and their highest (None without cells).
    pub top_m: Option<f64>,
    /// Height above the floor the final view aims at, metres.
    pub aim_height_m: f64,
}

impl ObjectEstimate {
    /// Estimates the object near `goal_cell`. `scores` are the query's per-cell scores (`[S·S]`, higher is
    /// better; empty: all cells weigh the same).
    pub fn locate(
        map: &LatentMap,
        occupancy: &Occupancy,
        scores: &[f32],
        goal_cell: (usize, usize),
    ) -> Self {
        let s = occupancy.size_cells;
        let floor = -map.height_config.camera_height_m;
        let wall_top = map.height_config.robot_height_m - WALL_TOP_MARGIN_M;
        let top_of = |c: usize| map.heights.obstacle_top_m[c] as f64 - floor;
        let weight = |c: usize| scores.get(c).map_or(1.0, |&v| (v as f64).max(1e-6));
        let radius = OBJECT_SEARCH_RADIUS_M / occupancy.cell_size_m;
        let (gr, gq) = (goal_cell.0 as f64, goal_cell.1 as f64);
        let dist = |c: usize| ((c / s) as f64 - gr).hypot((c % s) as f64 - gq);
        // Object cells: non-wall obstacles, the object may reach beyond the search radius (a bed's foot
        // near the goal); candidates for the peak: those within it.
        let object_cell: Vec<bool> = (0..s * s)
            .map(|c| {
                occupancy.state[c] == CellState::Obstacle
                    && dist(c) <= 2.0 * radius
                    && top_of(c).is_finite()
                    && top_of(c) < wall_top
            })
            .collect();
        let candidate: Vec<bool> = (0..s * s)
            .map(|c| object_cell[c] && dist(c) <= radius)
            .collect();
        // The peak: the candidate whose 3 × 3 neighbourhood of object cells scores most (a lone cell of a
        // blurred score map weighs less than the body of an object); ties go to the cell nearest the goal.
        let neighbours = |c: usize| {
            let (r, q) = ((c / s) as i64, (c % s) as i64);
            (-1..=1)
                .flat_map(move |dr| (-1..=1).map(move |dq| (r + dr, q + dq)))
                .filter(move |&(rr, qq)| rr >= 0 && qq >= 0 && rr < s as i64 && qq < s as i64)
                .map(move |(rr, qq)| rr as usize * s + qq as usize)
        };
        let density = |c: usize| {
            neighbours(c)
                .filter(|&n| object_cell[n])
                .map(weight)
                .sum::<f64>()
        };
        let sigma = PEAK_DISTANCE_SCALE_M / occupancy.cell_size_m;
        let peak_score = |c: usize| density(c) * (-0.5 * (dist(c) / sigma).powi(2)).exp();
        let peak = (0..s * s).filter(|&c| candidate[c]).max_by(|&a, &b| {
            peak_score(a)
                .total_cmp(&peak_score(b))
                .then(dist(b).total_cmp(&dist(a)))
                .then(b.cmp(&a))
        });
        let goal_centre = map.grid.cell_center_m(goal_cell.0, goal_cell.1);
        let Some(peak) = peak else {
            return ObjectEstimate {
                cells: Vec::new(),
                aim_cells: Vec::new(),
                centre_m: goal_centre,
                centre_cell: goal_cell,
                top_m: None,
                aim_height_m: DEFAULT_AIM_HEIGHT_M,
            };
        };
        // The object: the peak's 8-connected group of object cells.
        let mut in_group = vec![false; s * s];
        in_group[peak] = true;
        let mut members = vec![peak];
        let mut k = 0;
        while k < members.len() {
            let c = members[k];
            k += 1;
            for n in neighbours(c) {
                if object_cell[n] && !in_group[n] {
                    in_group[n] = true;
                    members.push(n);
                }
            }
        }
        members.sort_unstable();
        // Aim at the part of it around the peak (a table with chairs is one group, a bed is long).
        let (pr, pq) = ((peak / s) as f64, (peak % s) as f64);
        let reach = AIM_REGION_M / occupancy.cell_size_m;
        let region: Vec<usize> = members
            .iter()
            .copied()
            .filter(|&c| ((c / s) as f64 - pr).hypot((c % s) as f64 - pq) <= reach + 1e-9)
            .collect();
        let total: f64 = region.iter().map(|&c| weight(c)).sum();
        let mean = |f: &dyn Fn(usize) -> f64| {
            region.iter().map(|&c| weight(c) * f(c)).sum::<f64>() / total
        };
        let centre_m = (
            mean(&|c| map.grid.cell_center_m(c / s, c % s).0),
            mean(&|c| map.grid.cell_center_m(c / s, c % s).1),
        );
        // Between the mean and the highest top of the region: a TV above its stand, a chair's back above
        // its seat.
        let top = 0.5 * (mean(&top_of) + region.iter().map(|&c| top_of(c)).fold(0.0, f64::max));
        let centre_cell = map
            .grid
            .cell_of(centre_m.0 as f32, centre_m.1 as f32)
            .unwrap_or(goal_cell);
        let top_weight = region.iter().map(|&c| weight(c)).fold(0.0, f64::max);
        ObjectEstimate {
            cells: members.iter().map(|&c| (c / s, c % s)).collect(),
            aim_cells: region
                .iter()
                .map(|&c| ((c / s, c % s), weight(c) / top_weight))
                .collect(),
            centre_m,
            centre_cell,
            top_m: Some(top),
            aim_height_m: (top - AIM_BELOW_TOP_M).max(top / 2.0),
        }
    }

    /// Camera pitch that looks from a camera at `camera_height_m` above the floor, `distance_m` away on the
    /// floor plane, at the aim point, radians (negative: down), within [−60°, 0°] ([`clamp_pitch`]).
    pub fn pitch_from(&self, distance_m: f64, camera_height_m: f64) -> f64 {
        clamp_pitch((self.aim_height_m - camera_height_m).atan2(distance_m.max(1e-3)))
    }
}

/// Steepest pitch a final view looks down, radians (60°): further down a view shows an object's top, not what
/// it is.
pub const MAX_LOOK_DOWN_RAD: f64 = std::f64::consts::FRAC_PI_3;

/// `pitch_rad` kept within [−[`MAX_LOOK_DOWN_RAD`], 0].
pub fn clamp_pitch(pitch_rad: f64) -> f64 {
    pitch_rad.clamp(-MAX_LOOK_DOWN_RAD, 0.0)
}

/// Half-width of the image centre region a planned view should fill, in tangent units of lernr's 90° camera:
/// the central box with a quarter of each side (±0.25 of the half-width), the region `lernr eval --previews`
/// checks.
pub const CENTRE_REGION_HALF_TAN: f64 = 0.25;

/// A ray that meets one of the object's columns more than this far below its top sees what is under the
/// object's top part (a stand, a cabinet, the floor under a TV on the wall), not the object, metres.
pub const VIEW_OBJECT_BAND_M: f64 = 0.3;

/// How far the sides of an object's boundary cells (those facing cells that are not obstacles) are pulled in
/// for the view planner's rays, metres: a cell is an obstacle as soon as part of it is, so on average the
/// object reaches half way into its boundary cells.
pub const VIEW_EDGE_INSET_M: f64 = 0.0625;

/// Rays per side cast through the centre region to predict what it shows.
pub const VIEW_RAYS_PER_SIDE: usize = 5;

/// Reach of those rays, metres.
pub const VIEW_RAY_RANGE_M: f64 = 4.0;

/// Headings tried around the bearing of the object's centre, degrees.
pub const VIEW_YAW_OFFSETS_DEG: [f64; 13] = [
    0.0, -5.0, 5.0, -10.0, 10.0, -15.0, 15.0, -20.0, 20.0, -25.0, 25.0, -30.0, 30.0,
];

/// Pitches tried around the one that looks at the aim point, degrees (kept within [−60°, 0°]).
pub const VIEW_PITCH_OFFSETS_DEG: [f64; 5] = [0.0, -7.5, 7.5, -15.0, 15.0];

/// How far the view actually taken may be off the planned one in heading and pitch, degrees: the object
/// estimate and the map's cells are a fraction of a cell off, which close by is several degrees. A view's
/// predicted coverage is the mean over the 3 × 3 views at these offsets around it, so a view that keeps the
/// object in the centre when slightly off beats one that only just does.
pub const VIEW_UNCERTAINTY_DEG: (f64, f64) = (5.0, 7.5);

/// Path ends whose predicted coverage is within this of the best count as equally good views; the distance
/// rules of [`plan_path`] choose among them.
pub const VIEW_COVERAGE_SLACK: f64 = 0.05;

/// A view of the object planned on the map (no rendering): where to look from a spot, and how much of the
/// image centre region the map predicts the object fills.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlannedView {
    /// lernr's yaw, radians.
    pub yaw_rad: f64,
    /// Camera pitch, radians (negative: down), within [−60°, 0°].
    pub pitch_rad: f64,
    /// Predicted share of the centre region's rays whose first hit is the object, weighted by the query's
    /// score of the cell hit ([`ObjectEstimate::aim_cells`]), in [0, 1]: the mean over this view and its
    /// neighbours [`VIEW_UNCERTAINTY_DEG`] off in heading and pitch ([`ViewPlanner::best_view`]).
    pub coverage: f64,
}

/// Predicts views of an object from the map's 2.5-D geometry: every obstacle cell is a box from its lowest
/// obstacle point (the floor in maps without one) to its obstacle top, its sides facing cells that are not
/// obstacles pulled in by [`VIEW_EDGE_INSET_M`] (walls, and cells without a top, are whole cells up to the
/// ceiling); a ray ends at the first box or the floor it meets, and sees the object where it meets one of its
/// boxes within [`VIEW_OBJECT_BAND_M`] of the top. Cheap enough to try every candidate path end and dozens of
/// headings.
pub struct ViewPlanner<'a> {
    map: &'a LatentMap,
    occupancy: &'a Occupancy,
    object: &'a ObjectEstimate,
    /// Per cell: the object's weight where it is one of its `aim_cells`, else 0.
    target: Vec<f64>,
    /// `(yaw, pitch)` offsets of [`ViewPlanner::best_view`], degrees, smaller ones first.
    offsets_deg: Vec<(f64, f64)>,
    /// [`VIEW_EDGE_INSET_M`] (a field so that tests can compare with whole-cell columns).
    edge_inset_m: f64,
}

impl<'a> ViewPlanner<'a> {
    pub fn new(map: &'a LatentMap, occupancy: &'a Occupancy, object: &'a ObjectEstimate) -> Self {
        let s = occupancy.size_cells;
        let mut target = vec![0.0; s * s];
        for &((r, q), w) in &object.aim_cells {
            target[r * s + q] = w;
        }
        // Smaller offsets first, so that ties keep them.
        let mut offsets_deg: Vec<(f64, f64)> = VIEW_PITCH_OFFSETS_DEG
            .iter()
            .flat_map(|&dp| VIEW_YAW_OFFSETS_DEG.iter().map(move |&dy| (dy, dp)))
            .collect();
        offsets_deg.sort_by(|a, b| (a.0.abs() + a.1.abs()).total_cmp(&(b.0.abs() + b.1.abs())));
        ViewPlanner {
            map,
            occupancy,
            object,
            target,
            offsets_deg,
            edge_inset_m: VIEW_EDGE_INSET_M,
        }
    }

    /// What the ray from the camera at `eye_m` (map frame `(x, z)`, at camera height) along `direction` (map
    /// frame, unit) hits first: the object's weight, or 0 for anything else or nothing within reach. Walks the
    /// cells the ray's ground track crosses (Amanatides–Woo), so every column is met at its face or top.
    fn ray_hit(&self, eye_m: (f64, f64), direction: &nalgebra::Vector3<f64>) -> f64 {
        let s = self.occupancy.size_cells as i64;
        let cell_m = self.map.grid.cell_size_m;
        let floor_y = -self.map.height_config.camera_height_m;
        let wall_top_y = floor_y + self.map.height_config.robot_height_m - WALL_TOP_MARGIN_M;
        // Grid coordinates (cells, rows ↔ x, columns ↔ z, as GridSpec::cell_of) of the eye and per metre of ray.
        let half = (s / 2) as f64;
        let (gr, gq) = (eye_m.0 / cell_m + half, eye_m.1 / cell_m + half);
        let (dr, dq) = (direction.x / cell_m, direction.z / cell_m);
        let (mut r, mut q) = (gr.floor() as i64, gq.floor() as i64);
        let axis = |g: f64, d: f64, cell: i64| -> (i64, f64, f64) {
            if d > 0.0 {
                (1, ((cell + 1) as f64 - g) / d, 1.0 / d)
            } else if d < 0.0 {
                (-1, (cell as f64 - g) / d, -1.0 / d)
            } else {
                (0, f64::INFINITY, f64::INFINITY)
            }
        };
        let (step_r, mut next_r, delta_r) = axis(gr, dr, r);
        let (step_q, mut next_q, delta_q) = axis(gq, dq, q);
        let floor_t = if direction.y < 0.0 {
            floor_y / direction.y
        } else {
            f64::INFINITY
        };
        let mut entry_t = 0.0;
        loop {
            if r < 0 || q < 0 || r >= s || q >= s || entry_t >= VIEW_RAY_RANGE_M {
                return 0.0;
            }
            let exit_t = next_r.min(next_q);
            let c = (r * s + q) as usize;
            if self.occupancy.state[c] == CellState::Obstacle {
                let top_y = self.map.heights.obstacle_top_m[c] as f64;
                if !top_y.is_finite() || top_y >= wall_top_y {
                    return 0.0;
                }
                if let Some(t) = self.column_hit(eye_m, direction, (r, q), top_y) {
                    // What the ray meets more than the band below the top is under the object, not it.
                    return if t * direction.y >= top_y - VIEW_OBJECT_BAND_M {
                        self.target[c]
                    } else {
                        0.0
                    };
                }
            }
            if floor_t <= exit_t {
                return 0.0;
            }
            if next_r < next_q {
                r += step_r;
                entry_t = next_r;
                next_r += delta_r;
            } else {
                q += step_q;
                entry_t = next_q;
                next_q += delta_q;
            }
        }
    }

    /// Where (ray parameter, metres from the eye) the ray from `eye_m` along `direction` first meets the column
    /// of obstacle cell `(r, q)`, if it does: a box from the cell's lowest obstacle point (the floor where that
    /// is unknown) to `top_y`, whose sides facing cells that are not obstacles are pulled in by
    /// [`VIEW_EDGE_INSET_M`] (the object's edge lies somewhere inside its boundary cells; the wall of columns
    /// an object's inner cells make stays closed).
    fn column_hit(
        &self,
        eye_m: (f64, f64),
        direction: &nalgebra::Vector3<f64>,
        (r, q): (i64, i64),
        top_y: f64,
    ) -> Option<f64> {
        let s = self.occupancy.size_cells as i64;
        let cell_m = self.map.grid.cell_size_m;
        let floor_y = -self.map.height_config.camera_height_m;
        let inset = self.edge_inset_m;
        let solid = |rr: i64, qq: i64| {
            rr >= 0
                && qq >= 0
                && rr < s
                && qq < s
                && self.occupancy.state[(rr * s + qq) as usize] == CellState::Obstacle
        };
        let side = |lo: f64, lo_neighbour: bool, hi_neighbour: bool| {
            (
                lo + if lo_neighbour { 0.0 } else { inset },
                lo + cell_m - if hi_neighbour { 0.0 } else { inset },
            )
        };
        let (corner_x, corner_z) = self.map.grid.cell_corner_m(r as usize, q as usize);
        let (x_lo, x_hi) = side(corner_x, solid(r - 1, q), solid(r + 1, q));
        let (z_lo, z_hi) = side(corner_z, solid(r, q - 1), solid(r, q + 1));
        let bottom = self.map.heights.obstacle_bottom_m[(r * s + q) as usize] as f64;
        let y_lo = if bottom.is_finite() {
            bottom.max(floor_y)
        } else {
            floor_y
        };
        let mut t_in = 0.0_f64;
        let mut t_out = f64::INFINITY;
        for (origin, d, lo, hi) in [
            (eye_m.0, direction.x, x_lo, x_hi),
            (0.0, direction.y, y_lo.min(top_y), top_y),
            (eye_m.1, direction.z, z_lo, z_hi),
        ] {
            if d.abs() < 1e-12 {
                if origin < lo || origin > hi {
                    return None;
                }
            } else {
                let (a, b) = ((lo - origin) / d, (hi - origin) / d);
                t_in = t_in.max(a.min(b));
                t_out = t_out.min(a.max(b));
            }
        }
        (t_in <= t_out).then_some(t_in)
    }

    /// Predicted coverage of the centre region from `eye_m` facing `yaw_rad`, pitched by `pitch_rad`.
    pub fn coverage(&self, eye_m: (f64, f64), yaw_rad: f64, pitch_rad: f64) -> f64 {
        let pose =
            crate::core::geometry::pose::look_pose(eye_m.0, 0.0, eye_m.1, yaw_rad, pitch_rad);
        let rotation = pose.fixed_view::<3, 3>(0, 0);
        let n = VIEW_RAYS_PER_SIDE;
        let tan = |i: usize| CENTRE_REGION_HALF_TAN * ((2 * i + 1) as f64 / n as f64 - 1.0);
        let mut total = 0.0;
        for i in 0..n {
            for j in 0..n {
                let d = (rotation * nalgebra::Vector3::new(tan(i), tan(j), -1.0)).normalize();
                total += self.ray_hit(eye_m, &d);
            }
        }
        total / (n * n) as f64
    }

    /// The heading and pitch around the object's bearing and aim point (offsets [`VIEW_YAW_OFFSETS_DEG`] ×
    /// [`VIEW_PITCH_OFFSETS_DEG`]) with the highest expected coverage from `eye_m`: the mean of
    /// [`ViewPlanner::coverage`] over the 3 × 3 views [`VIEW_UNCERTAINTY_DEG`] apart around it (pitches kept
    /// within [−60°, 0°]); ties keep the smaller offsets. Without object cells: facing the bearing at the aim
    /// pitch, coverage 0.
    pub fn best_view(&self, eye_m: (f64, f64)) -> PlannedView {
        let (dx, dz) = (
            self.object.centre_m.0 - eye_m.0,
            self.object.centre_m.1 - eye_m.1,
        );
        let bearing = (-dx).atan2(-dz);
        let aim_pitch = self
            .object
            .pitch_from(dx.hypot(dz), self.map.height_config.camera_height_m);
        let mut best = PlannedView {
            yaw_rad: bearing,
            pitch_rad: aim_pitch,
            coverage: 0.0,
        };
        if self.object.aim_cells.is_empty() {
            return best;
        }
        let view_at = |dy: f64, dp: f64| {
            (
                bearing + dy.to_radians(),
                clamp_pitch(aim_pitch + dp.to_radians()),
            )
        };
        // Coverage per offset, each computed once (keys: half degrees).
        let mut memo: std::collections::HashMap<(i64, i64), f64> = Default::default();
        let mut raw = |dy: f64, dp: f64| {
            *memo
                .entry(((dy * 2.0).round() as i64, (dp * 2.0).round() as i64))
                .or_insert_with(|| {
                    let (yaw, pitch) = view_at(dy, dp);
                    self.coverage(eye_m, yaw, pitch)
                })
        };
        let (ey, ep) = VIEW_UNCERTAINTY_DEG;
        for (k, &(dy, dp)) in self.offsets_deg.iter().enumerate() {
            let (yaw, pitch) = view_at(dy, dp);
            let mut sum = 0.0;
            for ky in [-ey, 0.0, ey] {
                for kp in [-ep, 0.0, ep] {
                    sum += raw(dy + ky, dp + kp);
                }
            }
            let coverage = sum / 9.0;
            if k == 0 || coverage > best.coverage + 1e-9 {
                best = PlannedView {
                    yaw_rad: yaw,
                    pitch_rad: pitch,
                    coverage,
                };
            }
        }
        best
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
    /// The best view of the object from the path's end ([`ViewPlanner::best_view`]), planned whether or not
    /// the end was chosen by it.
    pub end_view: PlannedView,
}

/// Why no path was found.
fn unreachable(msg: String) -> Error {
    Error::Unreachable(msg)
}

/// How far from the goal cell a path should stop, metres: close enough to count as reached (< 1 m), far
/// enough to see the object rather than stand in it.
pub const STANDOFF_M: f64 = 0.75;

/// Distances from the object's centre a path end should keep to frame the object, metres: the camera at
/// 1.25 m looks down at it within the 90° field of view without standing over it.
pub const VIEWING_DISTANCE_M: (f64, f64) = (0.75, 1.75);

/// Without object cells on the map, obstacle cells this close to the goal are taken for the object itself and do
/// not block the line of sight, metres.
pub const SIGHT_IGNORE_M: f64 = 0.6;

/// The cell (row-major index) a path from the map-frame position `start_m` (metres) starts in: the traversable
/// cell nearest it. Errors when `start_m` is outside the map or the map has no traversable cell.
pub fn start_cell(map: &LatentMap, occupancy: &Occupancy, start_m: (f64, f64)) -> Result<usize> {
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
pub fn start_position_m(map: &LatentMap, from: Option<&Pose>) -> Result<(f64, f64)> {
    let pose = match from {
        Some(p) => p,
        None => map.frame_poses.last().ok_or(Error::MapHasNoFrames)?,
    };
    Ok((pose[(0, 3)], pose[(2, 3)]))
}

/// Farthest a path may end from its goal cell, metres (the "reach within 1 m of the goal").
pub const END_WITHIN_M: f64 = 1.0;

/// The cells (row-major indices) [`plan_path`] may end in: reachable from `start` (a cell index, see
/// [`start_cell`]) and less than [`END_WITHIN_M`] from `goal_cell`.
pub fn end_candidates(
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
fn allowed_ends(occupancy: &Occupancy, costs: &[f64], goal_cell: (usize, usize)) -> Vec<bool> {
    costs
        .iter()
        .enumerate()
        .map(|(c, cost)| {
            cost.is_finite() && goal_distance_m(occupancy, c, goal_cell) < END_WITHIN_M
        })
        .collect()
}

/// Distance between the centres of cell `c` (row-major index) and `goal_cell`, metres.
fn goal_distance_m(occupancy: &Occupancy, c: usize, goal_cell: (usize, usize)) -> f64 {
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
pub fn plan_path(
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
        end_view: views[end].unwrap_or_else(|| view_from(end)),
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

/// Top-down picture of the occupancy (free light, near obstacles darker, obstacles dark, unknown grey) with
/// paths (blue), their starts (green) and ends (red), the objects they go to (purple, the aim point's cell
/// brighter) and an optional robot position (orange), `px` pixels per cell, cropped to the known cells.
pub fn occupancy_picture(
    occupancy: &Occupancy,
    legs: &[(&PlannedPath, Option<&ObjectEstimate>)],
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
    for (_, object) in legs {
        if let Some(o) = object {
            for &(r, q) in &o.cells {
                fill(&mut img, r, q, [150, 60, 190], 0);
            }
            fill(
                &mut img,
                o.centre_cell.0,
                o.centre_cell.1,
                [220, 120, 255],
                px / 6,
            );
        }
    }
    for (p, _) in legs {
        for &(r, q) in &p.cells {
            fill(&mut img, r, q, [40, 110, 230], px / 4);
        }
    }
    for (p, _) in legs {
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

    /// A square map of 0.25 m cells laid out by `rows` (`#` obstacle), whose obstacle tops are `tops` (height
    /// above the floor, metres), with its occupancy.
    fn map_with_tops(rows: &[&str], tops: &[((usize, usize), f64)]) -> (LatentMap, Occupancy) {
        let mut map = LatentMap::new(
            crate::core::geometry::GridSpec::new(rows.len(), 0.25).unwrap(),
            32,
            Pose::identity(),
            crate::map::HeightConfig::default(),
        )
        .unwrap();
        let floor = -map.height_config.camera_height_m;
        for &((r, q), top) in tops {
            map.heights.obstacle_top_m[r * rows.len() + q] = (floor + top) as f32;
        }
        (map, grid(rows))
    }

    #[test]
    fn object_estimate_finds_the_object_by_the_goal_and_skips_walls() {
        let rows = [
            "############",
            "............",
            "............",
            "............",
            "....##......",
            "....##......",
            "............",
            "............",
            ".........#..",
            "............",
            "............",
            "............",
        ];
        let mut tops: Vec<((usize, usize), f64)> = (0..12).map(|q| ((0, q), 1.49)).collect();
        tops.extend([((4, 4), 0.6), ((4, 5), 0.6), ((5, 4), 0.4), ((5, 5), 0.4)]);
        tops.push(((8, 9), 0.9));
        let (map, occ) = map_with_tops(&rows, &tops);
        // The goal cell found by a query lies next to the 2 × 2 object; the wall row (top at robot height)
        // and the far lone cell are not it.
        let goal = (3, 5);
        let scores = vec![0.5f32; 144];
        let est = ObjectEstimate::locate(&map, &occ, &scores, goal);
        assert_eq!(est.cells, vec![(4, 4), (4, 5), (5, 4), (5, 5)]);
        // Centroid of the four cells (equal scores): between rows 4/5 and columns 4/5.
        let (cx, cz) = map.grid.cell_center_m(4, 4);
        assert!(
            (est.centre_m.0 - (cx + 0.125)).abs() < 1e-9,
            "{:?}",
            est.centre_m
        );
        assert!(
            (est.centre_m.1 - (cz + 0.125)).abs() < 1e-9,
            "{:?}",
            est.centre_m
        );
        // Top: mean of the mean (0.5) and the highest (0.6) = 0.55; aim 0.2 m below it, not below the middle.
        let top = est.top_m.unwrap();
        assert!((top - 0.55).abs() < 1e-6, "{top}");
        assert!(
            (est.aim_height_m - 0.35).abs() < 1e-6,
            "{}",
            est.aim_height_m
        );
        // Scores weigh the centroid: the top row of the object scoring 3× pulls it up by a quarter cell.
        let mut weighted = scores.clone();
        weighted[4 * 12 + 4] = 1.5;
        weighted[4 * 12 + 5] = 1.5;
        let est = ObjectEstimate::locate(&map, &occ, &weighted, goal);
        assert!(
            (est.centre_m.0 - (cx + 0.0625)).abs() < 1e-9,
            "{:?}",
            est.centre_m
        );
        // Nothing but the wall near the goal: the goal cell stands in, at the default height.
        let est = ObjectEstimate::locate(&map, &occ, &scores, (1, 10));
        assert!(est.cells.is_empty());
        assert_eq!(est.centre_cell, (1, 10));
        assert_eq!(est.aim_height_m, DEFAULT_AIM_HEIGHT_M);
    }

    #[test]
    fn picture_marks_paths_ends_and_the_object() {
        let occ = grid(&["....", "..##", "....", "...."]);
        let path = PlannedPath {
            cells: vec![(3, 0), (2, 1), (2, 2)],
            points_m: Vec::new(),
            length_m: 0.0,
            end_cell: (2, 2),
            end_to_goal_m: 0.0,
            end_view: PlannedView {
                yaw_rad: 0.0,
                pitch_rad: 0.0,
                coverage: 0.0,
            },
        };
        let object = ObjectEstimate {
            cells: vec![(1, 2), (1, 3)],
            aim_cells: vec![((1, 3), 1.0)],
            centre_m: (0.0, 0.0),
            centre_cell: (1, 3),
            top_m: Some(0.5),
            aim_height_m: 0.3,
        };
        let img = occupancy_picture(&occ, &[(&path, Some(&object))], Some((0, 0)), 6);
        // All cells are known, so no crop: 4 × 4 cells of 6 px; x ↔ row, y ↔ column.
        assert_eq!(img.dimensions(), (24, 24));
        let at = |r: u32, q: u32| img.get_pixel(r * 6 + 3, q * 6 + 3).0;
        assert_eq!(at(3, 0), [30, 170, 60]); // start
        assert_eq!(at(2, 1), [40, 110, 230]); // path
        assert_eq!(at(2, 2), [220, 40, 40]); // end
        assert_eq!(at(1, 2), [150, 60, 190]); // object
        assert_eq!(at(1, 3), [220, 120, 255]); // its aim cell
        assert_eq!(at(0, 0), [255, 150, 0]); // robot
        assert_eq!(at(0, 3), [235, 235, 225]); // free
    }

    /// A 12 × 12 map with a 4 × 3 object (rows 4–7, columns 4–6, top 1.0 m), optionally a wall segment in
    /// rows 5–6 of column 8, and the estimate of that object with all its cells weighing `weight`.
    fn planner_scene(wall: bool, weight: f64) -> (LatentMap, Occupancy, ObjectEstimate) {
        let mut rows = vec!["............".to_string(); 12];
        let object: Vec<(usize, usize)> =
            (4..8).flat_map(|r| (4..7).map(move |q| (r, q))).collect();
        let mut tops: Vec<((usize, usize), f64)> = object.iter().map(|&c| (c, 1.0)).collect();
        if wall {
            tops.extend([((5, 8), 1.49), ((6, 8), 1.49)]);
        }
        for &((r, q), _) in &tops {
            rows[r].replace_range(q..q + 1, "#");
        }
        let rows: Vec<&str> = rows.iter().map(String::as_str).collect();
        let (map, occ) = map_with_tops(&rows, &tops);
        let est = ObjectEstimate {
            cells: object.clone(),
            aim_cells: object.iter().map(|&c| (c, weight)).collect(),
            centre_m: (0.0, -0.125),
            centre_cell: (5, 5),
            top_m: Some(1.0),
            aim_height_m: 0.8,
        };
        (map, occ, est)
    }

    #[test]
    fn view_planner_sees_the_object_ahead_but_not_behind_over_or_through_a_wall() {
        // Eye between rows 5 and 6 (x = 0) in column 10 (z = 1.125 m); the object's near face at z = 0.25 m −
        // 0.0625 m (VIEW_EDGE_INSET_M: its side faces free cells), 0.9375 m ahead when facing −z (yaw 0), its
        // far face 1.5625 m ahead. A ray sees the object where it meets the near face within
        // VIEW_OBJECT_BAND_M (0.3 m) of the top, 0.25–0.55 m below the eye, or passes over the face and comes
        // down on the top before the far face. Pitched 20.5° down, the centre region's rows of rays leave
        // 31.8°, 26.2°, 20.5°, 14.8° and 9.2° down: they meet the face's plane 0.58, 0.46, 0.35 and (over the
        // top) 0.25 m below the eye, and the last comes down on the top 1.55 m ahead: all but the lowest row
        // see it.
        let (map, occ, est) = planner_scene(false, 1.0);
        let planner = ViewPlanner::new(&map, &occ, &est);
        let eye = (0.0, 1.125);
        let down = (-20.5f64).to_radians();
        assert_eq!(planner.coverage(eye, 0.0, down), 0.8);
        // With whole-cell columns the face is 0.875 m ahead and the lowest row meets it 0.54 m down: all see it.
        let mut whole = ViewPlanner::new(&map, &occ, &est);
        whole.edge_inset_m = 0.0;
        assert_eq!(whole.coverage(eye, 0.0, down), 1.0);
        // Facing away: the rays meet the floor or leave the map.
        assert_eq!(planner.coverage(eye, std::f64::consts::PI, down), 0.0);
        // Level: only the lowest row of rays (tangent 0.2 down, 5 of 25) drops below the top (0.25 m under
        // the eye) over the object, after 1.25 m (before its far face); the others pass above it.
        assert_eq!(planner.coverage(eye, 0.0, 0.0), 0.2);
        // Steeply down (−60°) the rays meet the face more than 0.5 m below the top or the floor before it.
        assert_eq!(planner.coverage(eye, 0.0, (-60f64).to_radians()), 0.0);
        // The best of the tried views: facing the bearing at the aim pitch, atan(−0.45 / 1.25) = −19.8° (aim
        // 0.8 m above the floor, centre 1.25 m away), where the rows leave 31.1°, 25.5°, 19.8°, 14.1° and 8.5°
        // down: the lowest meets the face 0.57 m down, too low, the top one comes down 1.67 m ahead, past the
        // far face. 7.5° steeper or shallower two rows miss as well, 5° to either side too, so the expected
        // coverage (the mean over the view and those eight neighbours) is 0.6 too; ties keep the smaller offset.
        let best = planner.best_view(eye);
        assert_eq!(best.yaw_rad, 0.0);
        assert!((best.pitch_rad - (-0.45f64).atan2(1.25)).abs() < 1e-12);
        assert_eq!(best.coverage, 0.6);
        // Off to the side and farther, the expected coverage is the mean over the 3 × 3 views around the best.
        let eye_off = (0.375, 1.375);
        let best = planner.best_view(eye_off);
        let (ey, ep) = VIEW_UNCERTAINTY_DEG;
        let around: Vec<f64> = [-ey, 0.0, ey]
            .iter()
            .flat_map(|dy| [-ep, 0.0, ep].map(|dp| (*dy, dp)))
            .map(|(dy, dp)| {
                let pitch = clamp_pitch(best.pitch_rad + dp.to_radians());
                planner.coverage(eye_off, best.yaw_rad + dy.to_radians(), pitch)
            })
            .collect();
        assert!(best.pitch_rad > -1.0 && best.pitch_rad < -0.15, "{best:?}");
        assert!((best.coverage - around.iter().sum::<f64>() / 9.0).abs() < 1e-12);
        assert!(around.iter().any(|&c| c != best.coverage), "{around:?}");
        // Cells weigh by the query's scores.
        let (map, occ, half) = planner_scene(false, 0.5);
        assert_eq!(
            ViewPlanner::new(&map, &occ, &half).coverage(eye, 0.0, down),
            0.4
        );
        // A wall (top at robot height) between the eye and the object hides it at any height.
        let (map, occ, est) = planner_scene(true, 1.0);
        let planner = ViewPlanner::new(&map, &occ, &est);
        assert_eq!(planner.coverage(eye, 0.0, down), 0.0);
        assert_eq!(planner.best_view(eye).coverage, 0.0);
    }

    #[test]
    fn view_rays_pass_under_hanging_columns_and_beside_an_objects_edge() {
        // A one-cell object at (6, 6) (x, z ∈ [0, 0.25] m), 1.0 m high (0.25 m below the eye); the eye in
        // column 10 (z = 1.125 m) looking along −z, falling 0.25 m per metre: past the near face at z = 0.25 m
        // (0.22 m below the eye, over the top) it comes down on the top at z = 0.125 m, the cell's middle.
        let build = |rows: &[&str], tops: &[((usize, usize), f64)]| {
            let mut rows: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
            for &((r, q), _) in tops {
                rows[r].replace_range(q..q + 1, "#");
            }
            let rows: Vec<&str> = rows.iter().map(String::as_str).collect();
            map_with_tops(&rows, tops)
        };
        let object = ObjectEstimate {
            cells: vec![(6, 6)],
            aim_cells: vec![((6, 6), 1.0)],
            centre_m: (0.125, 0.125),
            centre_cell: (6, 6),
            top_m: Some(1.0),
            aim_height_m: 0.8,
        };
        let direction = nalgebra::Vector3::new(0.0, -0.25, -1.0).normalize();
        let empty = ["............"; 12];
        let (map, occ) = build(&empty, &[((6, 6), 1.0)]);
        let planner = ViewPlanner::new(&map, &occ, &object);
        assert_eq!(planner.ray_hit((0.125, 1.125), &direction), 1.0);
        // 0.02 m inside the cell's side: the object's edge lies somewhere inside the cell, so the side open
        // to free cells is pulled in by VIEW_EDGE_INSET_M (0.0625 m) and the ray passes beside it…
        assert_eq!(planner.ray_hit((0.02, 1.125), &direction), 0.0);
        // …which a plain cell-sized column would not.
        let mut whole = ViewPlanner::new(&map, &occ, &object);
        whole.edge_inset_m = 0.0;
        assert_eq!(whole.ray_hit((0.02, 1.125), &direction), 1.0);
        // With an obstacle cell on that side ((5, 6), x ∈ [−0.25, 0]) the side stays where the cell ends.
        let (map, occ) = build(&empty, &[((6, 6), 1.0), ((5, 6), 1.0)]);
        let planner = ViewPlanner::new(&map, &occ, &object);
        assert_eq!(planner.ray_hit((0.02, 1.125), &direction), 1.0);

        // A cabinet hanging 1.2–1.4 m above the floor in (6, 8) (z ∈ [0.5, 0.75] m): the ray crosses that
        // cell 0.09–0.16 m below the eye (1.09–1.16 m above the floor), under it, and sees the object.
        let tops = [((6, 6), 1.0), ((6, 8), 1.4)];
        let (mut map, occ) = build(&empty, &tops);
        let floor = -map.height_config.camera_height_m;
        let planner = ViewPlanner::new(&map, &occ, &object);
        // A map without obstacle bottoms (from an older lernr) takes the cabinet for a column from the floor:
        // the ray meets its face 0.24 m below its top.
        assert_eq!(planner.ray_hit((0.125, 1.125), &direction), 0.0);
        map.heights.obstacle_bottom_m[6 * 12 + 8] = (floor + 1.2) as f32;
        map.heights.obstacle_bottom_m[6 * 12 + 6] = (floor + 0.15) as f32;
        let planner = ViewPlanner::new(&map, &occ, &object);
        assert_eq!(planner.ray_hit((0.125, 1.125), &direction), 1.0);
    }

    #[test]
    fn view_planning_ends_where_the_map_predicts_a_better_view() {
        // A small plant (2 × 2 cells, 0.4 m high) against a low table (0.75 m; the same 8-connected group of
        // obstacle cells, so it does not block the line of sight), the query scoring the plant, its goal cell
        // on the table's side.
        let mut rows = vec!["................"; 16];
        rows[7] = ".........##.....";
        rows[8] = ".......####.....";
        rows[9] = ".......####.....";
        let plant = [(8, 7), (8, 8), (9, 7), (9, 8)];
        let mut tops: Vec<((usize, usize), f64)> = plant.iter().map(|&c| (c, 0.4)).collect();
        for r in 7..10 {
            tops.extend([((r, 9), 0.75), ((r, 10), 0.75)]);
        }
        let (map, occ) = map_with_tops(&rows, &tops);
        let mut scores = vec![0.0f32; 256];
        for &((r, q), _) in &tops {
            scores[r * 16 + q] = if plant.contains(&(r, q)) { 1.0 } else { 0.01 };
        }
        let goal = (8, 11);
        let est = ObjectEstimate::locate(&map, &occ, &scores, goal);
        assert_eq!(est.cells.len(), 10);
        let planner = ViewPlanner::new(&map, &occ, &est);
        let start = map.grid.cell_center_m(1, 1);
        let end_coverage = |planning: bool| {
            let path = plan_path(&map, &occ, start, goal, &est, planning).unwrap();
            let (r, q) = path.end_cell;
            assert!(path.end_to_goal_m < 1.0);
            (
                path.end_cell,
                planner.best_view(map.grid.cell_center_m(r, q)).coverage,
            )
        };
        let (plain_end, plain) = end_coverage(false);
        let (planned_end, planned) = end_coverage(true);
        // By distance alone: the viewing-distance spot nearest the plant, (6, 10), beside the table, which
        // hides most of the plant (the centre region sees the table's top there).
        assert_eq!(plain_end, (6, 10));
        assert!(plain < 0.3, "{plain}");
        // Planned: a spot on the plant's open side, more than twice the predicted view.
        assert!(
            planned > plain + 0.3 && planned_end.1 <= 8,
            "{planned_end:?} {planned}"
        );
    }

    #[test]
    fn pitch_looks_down_at_the_aim_point_within_limits() {
        let (map, occ) = map_with_tops(&["......"; 6], &[]);
        let est = ObjectEstimate::locate(&map, &occ, &[], (2, 2));
        // Aim 0.5 m, camera 1.25 m: 0.75 m down over 0.75 m is −45°; level with it 0; close up clamped at −60°.
        assert!((est.pitch_from(0.75, 1.25).to_degrees() + 45.0).abs() < 1e-9);
        assert_eq!(est.pitch_from(2.0, 0.5), 0.0);
        assert!((est.pitch_from(0.05, 1.25).to_degrees() + 60.0).abs() < 1e-9);
    }

    #[test]
    fn line_of_sight_is_blocked_by_walls_but_not_by_the_object_itself() {
        // 7 × 7 cells of 0.25 m; a wall in column 3 rows 0–4, the object at (6, 6) (rows 5–6, cols 5–6).
        let occ = grid(&[
            "...#...", "...#...", "...#...", "...#...", "...#...", ".....##", ".....##",
        ]);
        let s = 7;
        // Across the wall: blocked.
        assert!(!occ.line_of_sight(2 * s, 2 * s + 6, 0.6, &[]));
        // Along row 6 towards the object: its own cells within 0.6 m of the goal do not count.
        assert!(occ.line_of_sight(6 * s, 6 * s + 6, 0.6, &[]));
        // With nothing ignored the object's first cell blocks…
        assert!(!occ.line_of_sight(6 * s, 6 * s + 6, 0.0, &[]));
        // …unless it is listed as the object looked at; the wall still blocks when only the object is.
        assert!(occ.line_of_sight(6 * s, 6 * s + 6, 0.0, &[6 * s + 5]));
        assert!(!occ.line_of_sight(2 * s, 2 * s + 6, 0.0, &[5 * s + 5, 5 * s + 6]));
    }

    #[test]
    fn walled_in_goal_is_unreachable() {
        let occ = grid(&["..#..", "..#..", "###..", ".....", "....."]);
        let costs = occ.costs_from(0);
        assert!(costs[4].is_infinite() && costs[24].is_infinite());
        assert!(occ.shortest_path(0, 24).is_none());
    }

    #[test]
    fn end_candidates_are_the_reachable_cells_within_a_metre_of_the_goal() {
        // The goal (2, 4) is beyond a wall from the left third; 1 m is 4 cells of 0.25 m.
        let occ = grid(&["...#....."; 9]);
        let s = 9;
        let ends = end_candidates(&occ, 4 * s + 8, (2, 4));
        let within = |c: usize| ((c / s) as f64 - 2.0).hypot((c % s) as f64 - 4.0) < 4.0;
        let expected: Vec<usize> = (0..s * s).filter(|&c| c % s > 3 && within(c)).collect();
        assert_eq!(ends, expected);
        // From the left of the wall only the cells near the goal on that side.
        let expected: Vec<usize> = (0..s * s).filter(|&c| c % s < 3 && within(c)).collect();
        assert_eq!(expected.len(), 6 + 5); // columns 2 and 1
        assert_eq!(end_candidates(&occ, 0, (2, 4)), expected);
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

    /// A cell `(row, column)` and its (floor, obstacle) depth point counts.
    type CellCounts = ((usize, usize), (u32, u32));

    /// A `size`-cell square map of `cell_m` cells whose every cell has `default` (floor, obstacle) depth
    /// points, but those listed in `counts`.
    fn map_with_counts(
        size: usize,
        cell_m: f64,
        default: (u32, u32),
        counts: &[CellCounts],
    ) -> LatentMap {
        let mut map = LatentMap::new(
            crate::core::geometry::GridSpec::new(size, cell_m).unwrap(),
            32,
            Pose::identity(),
            crate::map::HeightConfig::default(),
        )
        .unwrap();
        let mut set = |c: usize, (f, o): (u32, u32)| {
            map.heights.floor_count[c] = f;
            map.heights.obstacle_count[c] = o;
            map.heights.point_count[c] = f + o;
        };
        for c in 0..size * size {
            set(c, default);
        }
        for &((r, q), fo) in counts {
            set(r * size + q, fo);
        }
        map
    }

    /// Cells `(row, column)` of `rows` holding `mark`.
    fn marked(rows: &[&str], mark: char) -> Vec<bool> {
        rows.iter()
            .flat_map(|r| r.chars().map(move |c| c == mark))
            .collect()
    }

    /// `from_map` makes a cell an obstacle at ≥ `min_obstacle_points` obstacle points that are ≥
    /// `min_obstacle_share` of its floor + obstacle points, else free with any floor point, else unknown.
    #[test]
    fn from_map_classifies_cells_by_obstacle_count_and_share() {
        use CellState::{Free as F, Obstacle as O, Unknown as U};
        let counts = [
            ((0, 1), (3, 0)),   // floor only: free
            ((0, 2), (0, 5)),   // 5 obstacle points, share 1: obstacle
            ((0, 3), (45, 5)),  // 5 of 50 = exactly the 0.1 share: obstacle
            ((1, 0), (46, 5)),  // 5 of 51 < 0.1: free
            ((1, 1), (0, 4)),   // 4 < 5 obstacle points, no floor: unknown
            ((1, 2), (1, 4)),   // 4 < 5 obstacle points, some floor: free
            ((1, 3), (0, 1)),   // one obstacle point, no floor: unknown
            ((2, 0), (1, 0)),   // a single floor point: free
            ((2, 1), (90, 10)), // 10 of 100 = 0.1: obstacle
            ((2, 2), (91, 10)), // 10 of 101: free
            ((3, 3), (0, 200)), // obstacle
        ];
        let map = map_with_counts(4, 0.25, (0, 0), &counts);
        let occ = Occupancy::from_map(&map, OccupancyConfig::default());
        #[rustfmt::skip]
        let expected = vec![
            U, F, O, O,
            F, U, F, U,
            F, O, F, U,
            U, U, U, O,
        ];
        assert_eq!(occ.state, expected);
        assert_eq!(
            occ.traversable,
            expected.iter().map(|c| *c == F).collect::<Vec<_>>()
        );
        assert_eq!((occ.size_cells, occ.cell_size_m), (4, 0.25));
        assert_eq!(occ.config, OccupancyConfig::default());
        // One point is enough, but it takes half the points: (45, 5) and (46, 5) turn free, (0, 4), (1, 4)
        // and (0, 1) obstacles, (90, 10) and (91, 10) free.
        let config = OccupancyConfig {
            min_obstacle_points: 1,
            min_obstacle_share: 0.5,
            ..OccupancyConfig::default()
        };
        let occ = Occupancy::from_map(&map, config);
        #[rustfmt::skip]
        let expected = vec![
            U, F, O, F,
            F, O, O, O,
            F, F, F, U,
            U, U, U, O,
        ];
        assert_eq!(occ.state, expected);
    }

    /// `from_map` marks as near an obstacle exactly the cells whose edge gap to an obstacle cell,
    /// `hypot(max(|dr| − 1, 0), max(|dq| − 1, 0))` cells, is below the robot radius (clipped at the map edge).
    #[test]
    fn from_map_marks_cells_within_the_robot_radius_of_obstacles() {
        // Floor everywhere, obstacles at (0, 0) (a corner: clipped) and (5, 5); 0.25 m cells.
        let map = map_with_counts(10, 0.25, (20, 0), &[((0, 0), (0, 20)), ((5, 5), (0, 20))]);
        let near = |radius_m: f64| {
            let config = OccupancyConfig {
                robot_radius_m: radius_m,
                ..OccupancyConfig::default()
            };
            Occupancy::from_map(&map, config).near_obstacle
        };
        // 0.2 m = 0.8 cells: the obstacle and its 8 neighbours (gap 0).
        let r02 = [
            "nn........",
            "nn........",
            "..........",
            "..........",
            "....nnn...",
            "....nnn...",
            "....nnn...",
            "..........",
            "..........",
            "..........",
        ];
        assert_eq!(near(0.2), marked(&r02, 'n'));
        // 0.3 m = 1.2 cells: also two cells straight out and knight's moves (gap 1), not the 2-2 diagonals
        // (gap √2).
        let r03 = [
            "nnn.......",
            "nnn.......",
            "nn........",
            "....nnn...",
            "...nnnnn..",
            "...nnnnn..",
            "...nnnnn..",
            "....nnn...",
            "..........",
            "..........",
        ];
        assert_eq!(near(0.3), marked(&r03, 'n'));
        // 0.55 m = 2.2 cells (reach 3): gap 2 at 3 straight out or (3, 1), √2 at (2, 2), not √5 at (3, 2).
        let r055 = [
            "nnnn......",
            "nnnn......",
            "nnn.nnn...",
            "nn.nnnnn..",
            "..nnnnnnn.",
            "..nnnnnnn.",
            "..nnnnnnn.",
            "...nnnnn..",
            "....nnn...",
            "..........",
        ];
        assert_eq!(near(0.55), marked(&r055, 'n'));
        // Near cells stay traversable (clearance is a cost, not a wall).
        let occ = Occupancy::from_map(&map, OccupancyConfig::default());
        assert!(occ.traversable[4 * 10 + 4] && occ.near_obstacle[4 * 10 + 4]);
        assert!(!occ.traversable[5 * 10 + 5]);
    }

    /// Entering a cell near an obstacle costs [`NEAR_OBSTACLE_COST`] times the step: path costs from
    /// `costs_from` on a map built by `from_map` equal hand sums at 0.2 m and 0.3 m robot radius.
    #[test]
    fn clearance_cost_multiplies_steps_into_cells_near_obstacles() {
        let map = map_with_counts(10, 0.25, (20, 0), &[((5, 5), (0, 20))]);
        let costs = |radius_m: f64| {
            let config = OccupancyConfig {
                robot_radius_m: radius_m,
                ..OccupancyConfig::default()
            };
            Occupancy::from_map(&map, config).costs_from(5 * 10)
        };
        let at = |c: &[f64], r: usize, q: usize| c[r * 10 + q];
        let r2 = std::f64::consts::SQRT_2;
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        // 1.2 cells: (5, 3), (4, 3) and (5, 4) are near (gap 1, 1, 0), (5, 2), (4, 2) and (3, 3) are not.
        let c = costs(0.3);
        assert!(close(at(&c, 5, 1), 1.0));
        assert!(close(at(&c, 5, 2), 2.0));
        assert!(close(at(&c, 5, 3), 2.0 + 4.0));
        // (5, 0) → (4, 1) → (4, 2) → (4, 3): √2 + 1 + 4.
        assert!(close(at(&c, 4, 3), r2 + 1.0 + 4.0), "{}", at(&c, 4, 3));
        // (5, 3) → (5, 4): 6 + 4 (the diagonal from (4, 3), 5 + √2 + 4√2, is dearer).
        assert!(close(at(&c, 5, 4), 10.0), "{}", at(&c, 5, 4));
        // (3, 3) is a corner of the 5 × 5 box, not near: √2 + √2 + 1.
        assert!(close(at(&c, 3, 3), 2.0 * r2 + 1.0), "{}", at(&c, 3, 3));
        assert!(at(&c, 5, 5).is_infinite());
        // 0.8 cells: only the 8 neighbours of (5, 5) are near; (5, 3) costs 3, (5, 4) 3 + 4.
        let c = costs(0.2);
        assert!(close(at(&c, 5, 3), 3.0));
        assert!(close(at(&c, 5, 4), 7.0));
        assert!(close(at(&c, 4, 3), 2.0 + r2), "{}", at(&c, 4, 3));
        // (4, 4) from (4, 3) (not near now): 2 + √2 + 4, cheaper than diagonally from (3, 3), 1 + 2√2 + 4√2.
        assert!(close(at(&c, 4, 4), 6.0 + r2), "{}", at(&c, 4, 4));
    }

    /// Minimal 64-bit LCG (Knuth's MMIX constants) for reproducible random grids.
    struct Lcg(u64);

    impl Lcg {
        fn next(&mut self) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            self.0 >> 33
        }
        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }
    }

    /// A random `s` × `s` occupancy: about 25 % obstacles, 10 % unknown, the rest free, a third of all
    /// cells flagged near an obstacle at random.
    fn random_occupancy(rng: &mut Lcg, s: usize) -> Occupancy {
        let state: Vec<CellState> = (0..s * s)
            .map(|_| match rng.below(20) {
                0..=4 => CellState::Obstacle,
                5 | 6 => CellState::Unknown,
                _ => CellState::Free,
            })
            .collect();
        Occupancy {
            size_cells: s,
            cell_size_m: 0.25,
            traversable: state.iter().map(|c| *c == CellState::Free).collect(),
            near_obstacle: (0..s * s).map(|_| rng.below(3) == 0).collect(),
            state,
            config: OccupancyConfig::default(),
        }
    }

    /// The documented move rule, written out independently: a step to one of the 8 neighbours, into a
    /// traversable cell, a diagonal one only when neither cell it cuts past is an obstacle; it costs 1 or √2,
    /// times NEAR_OBSTACLE_COST into a cell near an obstacle. None: not a move.
    fn reference_step(occ: &Occupancy, a: usize, b: usize) -> Option<f64> {
        let s = occ.size_cells as i64;
        let (ra, qa) = (a as i64 / s, a as i64 % s);
        let (rb, qb) = (b as i64 / s, b as i64 % s);
        let (dr, dq) = (rb - ra, qb - qa);
        if a == b || dr.abs() > 1 || dq.abs() > 1 || !occ.traversable[b] {
            return None;
        }
        let diagonal = dr != 0 && dq != 0;
        if diagonal
            && (occ.state[(ra * s + qb) as usize] == CellState::Obstacle
                || occ.state[(rb * s + qa) as usize] == CellState::Obstacle)
        {
            return None;
        }
        let length = if diagonal { 2f64.sqrt() } else { 1.0 };
        Some(if occ.near_obstacle[b] {
            length * NEAR_OBSTACLE_COST
        } else {
            length
        })
    }

    /// Bellman-Ford over [`reference_step`]: the optimal cost from `start` to every cell.
    fn reference_costs(occ: &Occupancy, start: usize) -> Vec<f64> {
        let n = occ.size_cells * occ.size_cells;
        let mut cost = vec![f64::INFINITY; n];
        if !occ.traversable[start] {
            return cost;
        }
        cost[start] = 0.0;
        for _ in 0..n {
            let mut changed = false;
            for a in 0..n {
                if cost[a].is_infinite() {
                    continue;
                }
                for b in 0..n {
                    if let Some(step) = reference_step(occ, a, b) {
                        if cost[a] + step < cost[b] - 1e-12 {
                            cost[b] = cost[a] + step;
                            changed = true;
                        }
                    }
                }
            }
            if !changed {
                break;
            }
        }
        cost
    }

    /// On 40 seeded random grids, `shortest_path` returns, for every start and goal, a path of allowed moves
    /// (start first, goal last, no blocked cell) whose cost is the brute-force optimum to 1e-9, None exactly
    /// where the goal is unreachable; `costs_from` equals the brute-force costs everywhere.
    #[test]
    fn astar_and_dijkstra_match_a_brute_force_optimum_on_random_grids() {
        let mut rng = Lcg(0x5eed_1234);
        let (mut reachable, mut unreachable, mut detours) = (0usize, 0usize, 0usize);
        for _grid in 0..40 {
            let s = 3 + rng.below(10) as usize;
            let occ = random_occupancy(&mut rng, s);
            let starts: Vec<usize> = (0..4).map(|_| rng.below((s * s) as u64) as usize).collect();
            for &start in &starts {
                let reference = reference_costs(&occ, start);
                let dijkstra = occ.costs_from(start);
                for c in 0..s * s {
                    assert!(
                        (reference[c].is_infinite() && dijkstra[c].is_infinite())
                            || (reference[c] - dijkstra[c]).abs() < 1e-9,
                        "costs_from {start} → {c}: {} vs {}",
                        dijkstra[c],
                        reference[c]
                    );
                }
                for (goal, &optimum) in reference.iter().enumerate() {
                    let path = occ.shortest_path(start, goal);
                    if optimum.is_infinite() {
                        assert!(path.is_none(), "{start} → {goal}: {path:?}");
                        unreachable += 1;
                        continue;
                    }
                    let path = path.unwrap_or_else(|| panic!("{start} → {goal} reachable"));
                    assert_eq!(path.first(), Some(&start));
                    assert_eq!(path.last(), Some(&goal));
                    assert!(path.iter().all(|&c| occ.traversable[c]));
                    let cost: f64 = path
                        .windows(2)
                        .map(|w| {
                            reference_step(&occ, w[0], w[1])
                                .unwrap_or_else(|| panic!("{:?} is not a move", w))
                        })
                        .sum();
                    assert!(
                        (cost - optimum).abs() < 1e-9,
                        "{start} → {goal}: {cost} vs optimum {optimum}: {path:?}",
                    );
                    let (dr, dq) = (
                        (start / s).abs_diff(goal / s) as f64,
                        (start % s).abs_diff(goal % s) as f64,
                    );
                    let octile = dr.max(dq) + (2f64.sqrt() - 1.0) * dr.min(dq);
                    detours += (optimum > octile + 1e-9) as usize;
                    reachable += 1;
                }
            }
        }
        // The grids exercise every case: unreachable goals, straight runs and costlier-than-octile optima.
        assert!(
            reachable > 500 && unreachable > 500 && detours > 300,
            "{reachable} {unreachable} {detours}"
        );
    }
}
