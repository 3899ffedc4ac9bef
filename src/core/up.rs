//! Which way is up in a recording's world: given as an axis, read from the trajectory, or estimated from the
//! floor seen in the depth of the first frames.
//!
//! lernr's map frame has y along world up (the floor is the plane `y = −camera height`). Habitat and lernr's
//! own simulator have world y up; most motion-capture and SLAM outputs (TUM RGB-D, ScanNet) have z up.
//! [`estimate_world_up`] finds the dominant floor plane (RANSAC on the back-projected depth points of the
//! first frames, refined by a least-squares fit of its inliers), checks it against the cameras' mean up
//! vector, and snaps it to a world axis when it lies within [`AXIS_SNAP_DEG`] of one.

use std::str::FromStr;

use nalgebra::Vector3;

use crate::core::error::{Error, Result};
use crate::core::geometry::floor::{fit_plane, snap_to_axis};
pub use crate::core::geometry::floor::{UpEstimate, AXIS_SNAP_DEG};
use crate::core::rng::SimRng;
use crate::core::trajectory::Trajectory;

/// Frames of the start of a recording whose depth [`estimate_world_up`] reads.
pub const UP_ESTIMATE_FRAMES: usize = 10;
/// The floor estimate refuses a plane tilted more than this from the cameras' mean up vector, degrees.
pub const MAX_FLOOR_TILT_DEG: f64 = 40.0;
/// Points within this distance of a candidate plane are its inliers, metres.
const INLIER_DISTANCE_M: f64 = 0.03;
/// Depth readings used for the estimate: at most this far, metres (far readings are noisy).
const MAX_POINT_DEPTH_M: f32 = 6.0;
const RANSAC_ITERATIONS: usize = 2000;
const RANSAC_SCORED_POINTS: usize = 20_000;
/// Only points at least this far below the camera that saw them (along the cameras' mean up) are floor
/// candidates: walls, cupboards and the ceiling above the camera cannot be the floor.
const MIN_DROP_BELOW_CAMERA_M: f64 = 0.3;

/// How to decide world up (`--up`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpChoice {
    /// Estimate it from the recording ([`estimate_world_up`]).
    Auto,
    /// This unit vector in world coordinates.
    Axis([f64; 3]),
}

impl UpChoice {
    /// +y, Habitat's and lernr's own convention (what a trajectory without `world_up` means).
    pub const Y_UP: UpChoice = UpChoice::Axis([0.0, 1.0, 0.0]);
}

impl FromStr for UpChoice {
    type Err = Error;

    /// `auto`, `+x`, `-x`, `+y`, `-y`, `+z`, `-z` (or `x`, `y`, `z` for the positive axes).
    fn from_str(text: &str) -> Result<Self> {
        let axis = match text.trim() {
            "auto" => return Ok(UpChoice::Auto),
            "+x" | "x" => [1.0, 0.0, 0.0],
            "-x" => [-1.0, 0.0, 0.0],
            "+y" | "y" => [0.0, 1.0, 0.0],
            "-y" => [0.0, -1.0, 0.0],
            "+z" | "z" => [0.0, 0.0, 1.0],
            "-z" => [0.0, 0.0, -1.0],
            other => {
                return Err(Error::Config(format!(
                    "world up '{other}': expected auto, +x, -x, +y, -y, +z or -z"
                )))
            }
        };
        Ok(UpChoice::Axis(axis))
    }
}

/// The name of an axis direction (`+z`), or the vector's components.
pub fn up_name(up: &[f64; 3]) -> String {
    const NAMES: [(&str, [f64; 3]); 6] = [
        ("+x", [1.0, 0.0, 0.0]),
        ("-x", [-1.0, 0.0, 0.0]),
        ("+y", [0.0, 1.0, 0.0]),
        ("-y", [0.0, -1.0, 0.0]),
        ("+z", [0.0, 0.0, 1.0]),
        ("-z", [0.0, 0.0, -1.0]),
    ];
    NAMES
        .iter()
        .find(|(_, axis)| axis == up)
        .map(|(name, _)| name.to_string())
        .unwrap_or_else(|| format!("({:.4}, {:.4}, {:.4})", up[0], up[1], up[2]))
}

/// Resolves `choice` for `trajectory`: `None` takes the trajectory's (`world_up`, else +y, with the estimate
/// `lernr import` recorded), an axis is taken as given, `Auto` estimates it (and returns what it found).
pub fn resolve_up(
    choice: Option<UpChoice>,
    trajectory: &Trajectory,
) -> Result<([f64; 3], Option<UpEstimate>)> {
    match choice {
        None => Ok((
            trajectory.world_up.unwrap_or([0.0, 1.0, 0.0]),
            trajectory.world_up_estimate,
        )),
        Some(UpChoice::Axis(up)) => Ok((up, None)),
        Some(UpChoice::Auto) => {
            let estimate = estimate_world_up(trajectory, UP_ESTIMATE_FRAMES)?;
            Ok((estimate.up, Some(estimate)))
        }
    }
}

/// Estimates world up from the floor seen in the first `frames` frames of `trajectory`: their depth points
/// (every 4th pixel, at most 6 m away, at least 0.3 m below the camera along the cameras' mean up vector) in
/// world coordinates, the plane with most points within 3 cm among those below the first camera and tilted at
/// most [`MAX_FLOOR_TILT_DEG`] from the cameras' mean up (RANSAC, 2000 draws, seeded: the same recording gives
/// the same answer), refined by least squares on its inliers.
pub fn estimate_world_up(trajectory: &Trajectory, frames: usize) -> Result<UpEstimate> {
    let mean_up: Vector3<f64> = trajectory
        .frames
        .iter()
        .map(|f| f.camera_to_world.fixed_view::<3, 1>(0, 1).into_owned())
        .sum::<Vector3<f64>>()
        .normalize();
    let first = trajectory.frames[0].camera_to_world;
    let first_centre = first.fixed_view::<3, 1>(0, 3).into_owned();
    let points = floor_candidates(trajectory, frames, &mean_up)?;
    let no_floor = |why: String| {
        Error::Input(format!(
            "world up: no floor found in the depth of the first {} frames of {} ({why}); pass --up +x|-x|+y|-y|+z|-z",
            frames.min(trajectory.len()),
            trajectory.root.display()
        ))
    };
    if points.len() < 100 {
        return Err(no_floor(format!("{} depth points", points.len())));
    }
    let cos_tilt = MAX_FLOOR_TILT_DEG.to_radians().cos();
    let mut rng = SimRng::new(points.len() as u64, 0x5550);
    // Candidate planes are scored on at most RANSAC_SCORED_POINTS points (evenly strided), the winner refined on
    // all of them.
    let scored: Vec<Vector3<f64>> = points
        .iter()
        .step_by(points.len().div_ceil(RANSAC_SCORED_POINTS).max(1))
        .copied()
        .collect();
    let mut best: Option<(usize, Vector3<f64>, f64)> = None;
    for _ in 0..RANSAC_ITERATIONS {
        let (a, b, c) = (
            points[rng.index(points.len())],
            points[rng.index(points.len())],
            points[rng.index(points.len())],
        );
        let n = (b - a).cross(&(c - a));
        if n.norm() < 1e-9 {
            continue;
        }
        let mut n = n.normalize();
        if n.dot(&mean_up) < 0.0 {
            n = -n;
        }
        let offset = n.dot(&a);
        if n.dot(&mean_up) < cos_tilt || n.dot(&first_centre) - offset < 0.2 {
            continue;
        }
        let count = scored
            .iter()
            .filter(|p| (n.dot(p) - offset).abs() < INLIER_DISTANCE_M)
            .count();
        if best.is_none_or(|(c, _, _)| count > c) {
            best = Some((count, n, offset));
        }
    }
    let Some((_, n, offset)) = best else {
        return Err(no_floor(
            "no plane below the first camera within 40° of the cameras' up".into(),
        ));
    };
    let inliers: Vec<Vector3<f64>> = points
        .iter()
        .copied()
        .filter(|p| (n.dot(p) - offset).abs() < INLIER_DISTANCE_M)
        .collect();
    let (normal, centroid) = fit_plane(&inliers, &n);
    let offset = normal.dot(&centroid);
    let residual_m = (inliers
        .iter()
        .map(|p| (normal.dot(p) - offset).powi(2))
        .sum::<f64>()
        / inliers.len() as f64)
        .sqrt();
    let angle = |a: &Vector3<f64>, b: &Vector3<f64>| a.dot(b).clamp(-1.0, 1.0).acos().to_degrees();
    let (up, snapped_by_deg) = snap_to_axis(&normal);
    Ok(UpEstimate {
        up,
        floor_normal: [normal.x, normal.y, normal.z],
        snapped_by_deg,
        residual_m,
        inliers: inliers.len(),
        points: points.len(),
        tilt_from_cameras_deg: angle(&normal, &mean_up),
        first_camera_height_m: normal.dot(&first_centre) - offset,
    })
}

/// World-coordinate depth points of the first `frames` frames that could be floor: every 4th pixel in each
/// direction, readings up to [`MAX_POINT_DEPTH_M`], at least [`MIN_DROP_BELOW_CAMERA_M`] below their camera along
/// `mean_up`.
fn floor_candidates(
    trajectory: &Trajectory,
    frames: usize,
    mean_up: &Vector3<f64>,
) -> Result<Vec<Vector3<f64>>> {
    let intr = &trajectory.intrinsics;
    let (w, h) = (intr.width as usize, intr.height as usize);
    let mut points = Vec::new();
    for i in 0..frames.min(trajectory.len()) {
        let depth_m = trajectory.load_depth(i)?;
        let pose = &trajectory.frames[i].camera_to_world;
        let centre = pose.fixed_view::<3, 1>(0, 3).into_owned();
        for v in (0..h).step_by(4) {
            for u in (0..w).step_by(4) {
                let d = depth_m[v * w + u];
                if d <= 0.0 || d > MAX_POINT_DEPTH_M {
                    continue;
                }
                let d = d as f64;
                let cam = nalgebra::Vector4::new(
                    (u as f64 - intr.cx) / intr.fx * d,
                    -(v as f64 - intr.cy) / intr.fy * d,
                    -d,
                    1.0,
                );
                let p = (pose * cam).xyz();
                if mean_up.dot(&(centre - p)) >= MIN_DROP_BELOW_CAMERA_M {
                    points.push(p);
                }
            }
        }
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn up_choices_parse() {
        assert_eq!("auto".parse::<UpChoice>().unwrap(), UpChoice::Auto);
        assert_eq!(
            "+z".parse::<UpChoice>().unwrap(),
            UpChoice::Axis([0.0, 0.0, 1.0])
        );
        assert_eq!(
            "-x".parse::<UpChoice>().unwrap(),
            UpChoice::Axis([-1.0, 0.0, 0.0])
        );
        let e = "up".parse::<UpChoice>().unwrap_err().to_string();
        assert!(e.contains("expected auto, +x"), "{e}");
        assert_eq!(up_name(&[0.0, 0.0, -1.0]), "-z");
    }
}
