//! Which way is up in a recording's world: given as an axis, read from the trajectory, or estimated from the
//! floor seen in the depth of the first frames.
//!
//! lernr's map frame has y along world up (the floor is the plane `y = −camera height`). Habitat and lernr's
//! own simulator have world y up; most motion-capture and SLAM outputs (TUM RGB-D, ScanNet) have z up.
//! [`estimate_world_up`] finds the dominant floor plane (RANSAC on the back-projected depth points of the
//! first frames, refined by a least-squares fit of its inliers), checks it against the cameras' mean up
//! vector, and snaps it to a world axis when it lies within [`AXIS_SNAP_DEG`] of one.

use std::str::FromStr;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::core::error::{Error, Result};
use crate::core::rng::SimRng;
use crate::core::trajectory::Trajectory;

/// An estimate within this many degrees of a world axis is taken to be that axis (recordings' world frames
/// are almost always gravity-aligned; the snap removes the estimate's noise from the map frame).
pub const AXIS_SNAP_DEG: f64 = 2.0;
/// Frames of the start of a recording whose depth [`estimate_world_up`] reads.
pub const UP_ESTIMATE_FRAMES: usize = 10;
/// The floor estimate refuses a plane tilted more than this from the cameras' mean up vector, degrees.
pub const MAX_FLOOR_TILT_DEG: f64 = 40.0;
/// Points within this distance of a candidate plane are its inliers, metres.
const INLIER_DISTANCE_M: f64 = 0.03;
/// Depth readings used for the estimate: at most this far, metres (far readings are noisy).
const MAX_POINT_DEPTH_M: f32 = 6.0;
const RANSAC_ITERATIONS: usize = 2000;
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

/// What [`estimate_world_up`] found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UpEstimate {
    /// World up used: the floor's normal, or the world axis it was snapped to.
    pub up: [f64; 3],
    /// The floor's normal as fitted (unit, world coordinates, pointing to the cameras).
    pub floor_normal: [f64; 3],
    /// Angle between the fitted normal and `up`, degrees (0 unless snapped).
    pub snapped_by_deg: f64,
    /// RMS distance of the floor's inlier points from the fitted plane, metres.
    pub residual_m: f64,
    /// Depth points on the floor plane, of `points` read.
    pub inliers: usize,
    pub points: usize,
    /// Angle between the fitted normal and the cameras' mean up vector, degrees.
    pub tilt_from_cameras_deg: f64,
    /// Height of the first camera above the fitted floor, metres.
    pub first_camera_height_m: f64,
}

/// Resolves `choice` for `trajectory`: an axis as given, or the estimate (and what it found).
pub fn resolve_up(
    choice: Option<UpChoice>,
    trajectory: &Trajectory,
) -> Result<([f64; 3], Option<UpEstimate>)> {
    match choice {
        None => Ok((trajectory.world_up.unwrap_or([0.0, 1.0, 0.0]), None)),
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
        let count = points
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

/// `normal` snapped to the nearest world axis when within [`AXIS_SNAP_DEG`], with the angle it moved.
fn snap_to_axis(normal: &Vector3<f64>) -> ([f64; 3], f64) {
    let k = normal.iamax();
    let mut axis = [0.0; 3];
    axis[k] = normal[k].signum();
    let deg = normal[k].abs().clamp(-1.0, 1.0).acos().to_degrees();
    if deg <= AXIS_SNAP_DEG {
        (axis, deg)
    } else {
        ([normal.x, normal.y, normal.z], 0.0)
    }
}

/// The least-squares plane through `points`: unit normal (the smallest principal axis, on the side of `towards`)
/// and centroid.
fn fit_plane(points: &[Vector3<f64>], towards: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let centroid = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p - centroid;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let k = eig.eigenvalues.imin();
    let mut n: Vector3<f64> = eig.eigenvectors.column(k).into_owned().normalize();
    if n.dot(towards) < 0.0 {
        n = -n;
    }
    (n, centroid)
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
        let frame = trajectory.load_frame(i)?;
        let pose = &trajectory.frames[i].camera_to_world;
        let centre = pose.fixed_view::<3, 1>(0, 3).into_owned();
        for v in (0..h).step_by(4) {
            for u in (0..w).step_by(4) {
                let d = frame.depth_m[v * w + u];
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

    #[test]
    fn snapping() {
        let tilted = Vector3::new(0.0, 1.0f64.to_radians().sin(), 1.0f64.to_radians().cos());
        let (up, by) = snap_to_axis(&tilted);
        assert_eq!(up, [0.0, 0.0, 1.0]);
        assert!((by - 1.0).abs() < 1e-9);
        let far = Vector3::new(0.0, 5.0f64.to_radians().sin(), -5.0f64.to_radians().cos());
        let (up, by) = snap_to_axis(&far);
        assert_eq!(by, 0.0);
        assert!((up[2] + 5.0f64.to_radians().cos()).abs() < 1e-12);
    }

    #[test]
    fn plane_fit_recovers_a_tilted_normal() {
        let n = Vector3::new(0.1, 0.2, 0.97).normalize();
        let a = n.cross(&Vector3::x()).normalize();
        let b = n.cross(&a);
        let points: Vec<_> = (0..400)
            .map(|i| {
                let (s, t) = ((i % 20) as f64 * 0.1, (i / 20) as f64 * 0.1);
                a * s + b * t + n * 0.5
            })
            .collect();
        let (fit, c) = fit_plane(&points, &Vector3::z());
        assert!((fit - n).norm() < 1e-9);
        assert!((fit.dot(&c) - 0.5).abs() < 1e-9);
    }
}
