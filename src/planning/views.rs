//! View planning: how much of the image centre an object fills from a viewpoint, predicted on the map.

use serde::Serialize;

use super::*;
use crate::map::LatentMap;

/// Half-width of the image centre region a planned view should fill, in tangent units of lernr's 90° camera:
/// the central box with a quarter of each side (±0.25 of the half-width), the region `lernr eval --previews`
/// checks.
pub(crate) const CENTRE_REGION_HALF_TAN: f64 = 0.25;

/// A ray that meets one of the object's columns more than this far below its top sees what is under the
/// object's top part (a stand, a cabinet, the floor under a TV on the wall), not the object, metres.
pub(crate) const VIEW_OBJECT_BAND_M: f64 = 0.3;

/// How far the sides of an object's boundary cells (those facing cells that are not obstacles) are pulled in
/// for the view planner's rays, metres: a cell is an obstacle as soon as part of it is, so on average the
/// object reaches half way into its boundary cells.
pub(crate) const VIEW_EDGE_INSET_M: f64 = 0.0625;

/// Rays per side cast through the centre region to predict what it shows.
pub(crate) const VIEW_RAYS_PER_SIDE: usize = 5;

/// Reach of those rays, metres.
pub(crate) const VIEW_RAY_RANGE_M: f64 = 4.0;

/// Headings tried around the bearing of the object's centre, degrees.
pub(crate) const VIEW_YAW_OFFSETS_DEG: [f64; 13] = [
    0.0, -5.0, 5.0, -10.0, 10.0, -15.0, 15.0, -20.0, 20.0, -25.0, 25.0, -30.0, 30.0,
];

/// Pitches tried around the one that looks at the aim point, degrees (kept within [−60°, 0°]).
pub(crate) const VIEW_PITCH_OFFSETS_DEG: [f64; 5] = [0.0, -7.5, 7.5, -15.0, 15.0];

/// How far the view actually taken may be off the planned one in heading and pitch, degrees: the object
/// estimate and the map's cells are a fraction of a cell off, which close by is several degrees. A view's
/// predicted coverage is the mean over the 3 × 3 views at these offsets around it, so a view that keeps the
/// object in the centre when slightly off beats one that only just does.
pub(crate) const VIEW_UNCERTAINTY_DEG: (f64, f64) = (5.0, 7.5);

/// Path ends whose predicted coverage is within this of the best count as equally good views; the distance
/// rules of [`plan_path`] choose among them.
pub(crate) const VIEW_COVERAGE_SLACK: f64 = 0.05;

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
    /// neighbours `VIEW_UNCERTAINTY_DEG` off in heading and pitch (`ViewPlanner::best_view`).
    pub coverage: f64,
}

/// Predicts views of an object from the map's 2.5-D geometry: every obstacle cell is a box from its lowest
/// obstacle point (the floor in maps without one) to its obstacle top, its sides facing cells that are not
/// obstacles pulled in by [`VIEW_EDGE_INSET_M`] (walls, and cells without a top, are whole cells up to the
/// ceiling); a ray ends at the first box or the floor it meets, and sees the object where it meets one of its
/// boxes within [`VIEW_OBJECT_BAND_M`] of the top. Cheap enough to try every candidate path end and dozens of
/// headings.
pub(crate) struct ViewPlanner<'a> {
    map: &'a LatentMap,
    occupancy: &'a Occupancy,
    object: &'a ObjectEstimate,
    /// Per cell: the object's weight where it is one of its `aim_cells`, else 0.
    target: Vec<f64>,
    /// `(yaw, pitch)` offsets of [`ViewPlanner::best_view`], degrees, smaller ones first.
    offsets_deg: Vec<(f64, f64)>,
    /// [`VIEW_EDGE_INSET_M`] (a field so that tests can compare with whole-cell columns).
    pub(super) edge_inset_m: f64,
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
    pub(super) fn ray_hit(&self, eye_m: (f64, f64), direction: &nalgebra::Vector3<f64>) -> f64 {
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
    pub(crate) fn best_view(&self, eye_m: (f64, f64)) -> PlannedView {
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
