//! The floor plane of a recording: a least-squares plane fit, the snap of its normal to a world axis, and what
//! an estimate of world up from it found (`core::up::estimate_world_up`).

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// An estimate within this many degrees of a world axis is taken to be that axis (recordings' world frames
/// are almost always gravity-aligned; the snap removes the estimate's noise from the map frame).
pub const AXIS_SNAP_DEG: f64 = 2.0;
/// What `core::up::estimate_world_up` found: the floor plane and world up from it.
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

/// `normal` snapped to the nearest world axis when within [`AXIS_SNAP_DEG`], with the angle it moved.
pub(crate) fn snap_to_axis(normal: &Vector3<f64>) -> ([f64; 3], f64) {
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
pub(crate) fn fit_plane(
    points: &[Vector3<f64>],
    towards: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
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

#[cfg(test)]
mod tests {
    use super::*;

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
