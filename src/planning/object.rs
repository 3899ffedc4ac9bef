//! Where the object behind a goal cell is, and the pitch to look at it.

use serde::Serialize;

use super::*;
use crate::map::LatentMap;

/// Obstacle cells within this distance of the goal cell are searched for the object it stands for, metres
/// (a goal counts as found within 1 m of the object).
pub(crate) const OBJECT_SEARCH_RADIUS_M: f64 = 1.25;

/// The view aims at the object's cells within this distance of its best-scoring part, metres.
pub(crate) const AIM_REGION_M: f64 = 0.75;

/// The peak's neighbourhood score is discounted by a Gaussian of its distance to the goal cell with this
/// scale, metres: the goal cell is the query's best evidence of where the object is.
pub(crate) const PEAK_DISTANCE_SCALE_M: f64 = 0.75;

/// Obstacle cells whose top comes this close to robot height (the top of the obstacle band) are walls or tall
/// furniture, not an object to look at, metres. Small: a TV on its stand reaches 1.44 m.
pub(crate) const WALL_TOP_MARGIN_M: f64 = 0.03;

/// The view aims this far below the object's top (but not below its middle), metres: at the seat of a chair,
/// the mattress of a bed, the screen of a TV.
pub(crate) const AIM_BELOW_TOP_M: f64 = 0.2;

/// Height above the floor the view aims at when the map shows no object near the goal, metres.
pub(crate) const DEFAULT_AIM_HEIGHT_M: f64 = 0.5;

/// Where the object behind a goal cell is, from the map's occupancy, obstacle tops and the query's scores.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectEstimate {
    /// The object's obstacle cells `(row, column)`: among the non-wall obstacle cells within
    /// `OBJECT_SEARCH_RADIUS_M` of the goal, the 8-connected group of the peak (the cell whose 3 × 3
    /// neighbourhood of such cells scores most). Empty when there is none; the goal cell then stands in.
    pub cells: Vec<(usize, usize)>,
    /// The part of `cells` the view aims at: those within `AIM_REGION_M` of the peak, each with its query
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
    pub(crate) fn locate(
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
    pub(crate) fn pitch_from(&self, distance_m: f64, camera_height_m: f64) -> f64 {
        clamp_pitch((self.aim_height_m - camera_height_m).atan2(distance_m.max(1e-3)))
    }
}

/// Steepest pitch a final view looks down, radians (60°): further down a view shows an object's top, not what
/// it is.
pub(crate) const MAX_LOOK_DOWN_RAD: f64 = std::f64::consts::FRAC_PI_3;

/// `pitch_rad` kept within [−[`MAX_LOOK_DOWN_RAD`], 0].
pub(crate) fn clamp_pitch(pitch_rad: f64) -> f64 {
    pitch_rad.clamp(-MAX_LOOK_DOWN_RAD, 0.0)
}
