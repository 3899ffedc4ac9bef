//! Rigid poses: validation, inversion, yaw, and the map frame.

use nalgebra::{Matrix3, Matrix4, Vector3};

use crate::core::error::{Error, Result};

/// A 4 × 4 rigid transform in metres (f64). By convention a `camera_to_world` pose maps camera-frame points
/// into the world frame.
pub type Pose = Matrix4<f64>;

/// Tolerance on `RᵀR = I`, `det R = 1` and the last row when checking a pose is rigid.
pub(crate) const RIGID_TOLERANCE: f64 = 1e-4;

/// Builds a pose from 16 row-major numbers.
pub(crate) fn pose_from_row_major(values: &[f64]) -> Result<Pose> {
    if values.len() != 16 {
        return Err(Error::Pose(format!(
            "expected 16 numbers (a row-major 4x4 matrix), got {}",
            values.len()
        )));
    }
    let pose = Matrix4::from_row_slice(values);
    validate_rigid(&pose)?;
    Ok(pose)
}

/// The 16 row-major numbers of a pose.
pub fn pose_to_row_major(pose: &Pose) -> [f64; 16] {
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = pose[(r, c)];
        }
    }
    out
}

/// Checks that a pose is finite, has last row `[0 0 0 1]` and an orthonormal, right-handed rotation.
pub fn validate_rigid(pose: &Pose) -> Result<()> {
    if pose.iter().any(|v| !v.is_finite()) {
        return Err(Error::Pose("pose has non-finite entries".into()));
    }
    let last = pose.row(3);
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > RIGID_TOLERANCE {
        return Err(Error::Pose(format!(
            "last row must be [0, 0, 0, 1], got [{}, {}, {}, {}]",
            last[0], last[1], last[2], last[3]
        )));
    }
    let r: Matrix3<f64> = pose.fixed_view::<3, 3>(0, 0).into_owned();
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > RIGID_TOLERANCE {
        return Err(Error::Pose(format!(
            "rotation part is not orthonormal (max |RᵀR - I| = {err:.2e}); scale or shear is not allowed"
        )));
    }
    let det = r.determinant();
    if (det - 1.0).abs() > RIGID_TOLERANCE {
        return Err(Error::Pose(format!(
            "rotation part has determinant {det:.4}, expected +1 (a reflection?)"
        )));
    }
    Ok(())
}

/// Inverse of a rigid transform (`[Rᵀ, -Rᵀt]`).
pub fn rigid_inverse(pose: &Pose) -> Pose {
    let r = pose.fixed_view::<3, 3>(0, 0).transpose();
    let t = -(r * pose.fixed_view::<3, 1>(0, 3));
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    out
}

/// Rotation about +y by `yaw_rad` (right-handed): a camera with this rotation looks along
/// `(-sin yaw, 0, -cos yaw)`.
pub(crate) fn yaw_rotation(yaw_rad: f64) -> Matrix3<f64> {
    let (s, c) = yaw_rad.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// A pose with yaw-only rotation at position `(x, y, z)`.
pub fn yaw_pose(x: f64, y: f64, z: f64, yaw_rad: f64) -> Pose {
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&yaw_rotation(yaw_rad));
    out.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::new(x, y, z));
    out
}

/// A camera at `(x, y, z)` turned by `yaw_rad` about +y, then pitched by `pitch_rad` about its own x axis
/// (positive looks up).
pub fn look_pose(x: f64, y: f64, z: f64, yaw_rad: f64, pitch_rad: f64) -> Pose {
    let mut pose = yaw_pose(x, y, z, yaw_rad);
    let pitch = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), pitch_rad);
    let r = pose.fixed_view::<3, 3>(0, 0) * pitch.matrix();
    pose.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    pose
}

/// Yaw (radians, about +y) of a camera pose: the heading of its viewing direction (-z axis) projected onto
/// the horizontal plane. Pitch and roll are discarded.
pub fn yaw_of(camera_to_world: &Pose) -> f64 {
    let forward = -camera_to_world.fixed_view::<3, 1>(0, 2).into_owned();
    (-forward.x).atan2(-forward.z)
}

/// The map frame of a trajectory: the first camera's pose with pitch and roll removed (yaw only, y up,
/// origin at that camera). Returns `map_to_world`. For yaw-only trajectories this is RNR-Map's frame.
pub fn map_frame_from_first_camera(first_camera_to_world: &Pose) -> Pose {
    let t = first_camera_to_world.fixed_view::<3, 1>(0, 3);
    yaw_pose(t.x, t.y, t.z, yaw_of(first_camera_to_world))
}

/// The rotation that turns world up into +y: exact for the six axis directions (+y: the identity), the
/// smallest rotation between the two for any other unit vector. `up` must be a unit vector.
pub fn leveling_rotation(up: &[f64; 3]) -> Matrix3<f64> {
    /// Each axis direction with the rotation (rows) that takes it to +y.
    const AXES: [([f64; 3], [[f64; 3]; 3]); 6] = [
        (
            [0.0, 1.0, 0.0],
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        ),
        (
            [0.0, -1.0, 0.0],
            [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        ),
        (
            [0.0, 0.0, 1.0],
            [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]],
        ),
        (
            [0.0, 0.0, -1.0],
            [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
        ),
        (
            [1.0, 0.0, 0.0],
            [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
        ),
        (
            [-1.0, 0.0, 0.0],
            [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
        ),
    ];
    if let Some((_, rows)) = AXES.iter().find(|(axis, _)| axis == up) {
        return Matrix3::from_fn(|r, c| rows[r][c]);
    }
    let u = Vector3::new(up[0], up[1], up[2]).normalize();
    nalgebra::Rotation3::rotation_between(&u, &Vector3::y())
        // Antiparallel: half a turn about x.
        .unwrap_or_else(|| {
            nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        })
        .into_inner()
}

/// The map frame of a trajectory whose world up is `up` (a unit vector in world coordinates): origin at the
/// first camera, map y along world up, map −z along the first camera's viewing direction projected onto the
/// floor (its yaw about up). Returns `map_to_world`; with `up = +y` exactly [`map_frame_from_first_camera`].
pub fn map_frame_with_up(first_camera_to_world: &Pose, up: &[f64; 3]) -> Pose {
    let level = leveling_rotation(up);
    if level == Matrix3::identity() {
        return map_frame_from_first_camera(first_camera_to_world);
    }
    let mut to_level = Pose::identity();
    to_level.fixed_view_mut::<3, 3>(0, 0).copy_from(&level);
    let leveled = map_frame_from_first_camera(&(to_level * first_camera_to_world));
    rigid_inverse(&to_level) * leveled
}

/// Parses `x,z,yaw_deg` (metres, metres, degrees; in the map frame, camera at the map origin's height) into
/// a `camera_to_map` pose, or 16 comma/space-separated row-major numbers into a `camera_to_world` pose.
pub enum PoseArg {
    /// A camera pose in the map frame.
    Map(Pose),
    /// A camera pose in the trajectory's world frame.
    World(Pose),
}

impl PoseArg {
    /// Parses a command-line pose; see [`PoseArg`].
    pub fn parse(text: &str) -> Result<Self> {
        let numbers: std::result::Result<Vec<f64>, _> = text
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|s| !s.is_empty())
            .map(|s| s.parse::<f64>())
            .collect();
        let numbers = numbers.map_err(|e| {
            Error::Pose(format!(
                "cannot parse '{text}' as numbers ({e}); expected 'x,z,yaw_deg' or 16 numbers"
            ))
        })?;
        match numbers.len() {
            3 => {
                if numbers.iter().any(|v| !v.is_finite()) {
                    return Err(Error::Pose(format!("'{text}' has non-finite values")));
                }
                Ok(PoseArg::Map(yaw_pose(
                    numbers[0],
                    0.0,
                    numbers[1],
                    numbers[2].to_radians(),
                )))
            }
            16 => Ok(PoseArg::World(pose_from_row_major(&numbers)?)),
            n => Err(Error::Pose(format!(
                "'{text}' has {n} numbers; expected 3 ('x,z,yaw_deg' in the map frame) or 16 (row-major camera_to_world)"
            ))),
        }
    }

    /// The pose in the map frame, given the map's `map_to_world`.
    pub fn camera_to_map(&self, map_to_world: &Pose) -> Pose {
        match self {
            PoseArg::Map(p) => *p,
            PoseArg::World(p) => rigid_inverse(map_to_world) * p,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_round_trip_and_forward_direction() {
        for yaw in [-3.0, -1.0, 0.0, 0.5, 2.5] {
            let p = yaw_pose(1.0, 2.0, 3.0, yaw);
            assert!((yaw_of(&p) - yaw).abs() < 1e-12);
            let forward = p.fixed_view::<3, 3>(0, 0) * Vector3::new(0.0, 0.0, -1.0);
            assert!((forward.x + yaw.sin()).abs() < 1e-12 && (forward.z + yaw.cos()).abs() < 1e-12);
        }
    }

    #[test]
    fn map_frame_drops_pitch_and_roll() {
        let pitch = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), 0.3);
        let mut p = yaw_pose(1.0, 1.25, -2.0, 0.7);
        let r = p.fixed_view::<3, 3>(0, 0) * pitch.matrix();
        p.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        let m = map_frame_from_first_camera(&p);
        assert!((m - yaw_pose(1.0, 1.25, -2.0, 0.7)).abs().max() < 1e-12);
    }

    #[test]
    fn map_frame_with_any_up() {
        let first = look_pose(0.5, 1.2, -0.3, 0.8, -0.2);
        assert_eq!(
            map_frame_with_up(&first, &[0.0, 1.0, 0.0]),
            map_frame_from_first_camera(&first)
        );
        for up in [
            [0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0],
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.6, 0.0, 0.8],
        ] {
            let level = leveling_rotation(&up);
            assert!(
                (level * level.transpose() - Matrix3::identity())
                    .abs()
                    .max()
                    < 1e-12
            );
            assert!((level.determinant() - 1.0).abs() < 1e-12);
            let y = level * Vector3::new(up[0], up[1], up[2]);
            assert!((y - Vector3::y()).abs().max() < 1e-12, "{up:?}");
            // A world turned so that `up` is up: the camera seen in it gives the same map frame.
            let mut from_level = Pose::identity();
            from_level
                .fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&level.transpose());
            let camera_in_world = from_level * first;
            let m = map_frame_with_up(&camera_in_world, &up);
            let camera_to_map = rigid_inverse(&m) * camera_in_world;
            let expected = rigid_inverse(&map_frame_from_first_camera(&first)) * first;
            assert!((camera_to_map - expected).abs().max() < 1e-12, "{up:?}");
        }
    }

    #[test]
    fn rigid_checks() {
        let mut p = yaw_pose(0.0, 0.0, 0.0, 0.2);
        assert!(validate_rigid(&p).is_ok());
        assert!((rigid_inverse(&p) * p - Pose::identity()).abs().max() < 1e-12);
        p[(0, 0)] *= 2.0;
        assert!(validate_rigid(&p).is_err());
        let mut q = Pose::identity();
        q[(1, 3)] = f64::NAN;
        assert!(validate_rigid(&q).is_err());
        let mut m = Pose::identity();
        m[(0, 0)] = -1.0;
        assert!(validate_rigid(&m).is_err());
    }

    #[test]
    fn pose_args() {
        let m = yaw_pose(5.0, 1.0, 0.0, 0.0);
        match PoseArg::parse("1.5,-2,90").unwrap() {
            PoseArg::Map(p) => {
                assert!((p[(0, 3)] - 1.5).abs() < 1e-12 && (p[(2, 3)] + 2.0).abs() < 1e-12);
                assert!((yaw_of(&p) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
            }
            _ => panic!("expected a map pose"),
        }
        let world = PoseArg::parse("1 0 0 6  0 1 0 1  0 0 1 0  0 0 0 1").unwrap();
        let in_map = world.camera_to_map(&m);
        assert!((in_map[(0, 3)] - 1.0).abs() < 1e-12 && in_map[(1, 3)].abs() < 1e-12);
        assert!(PoseArg::parse("1,2").is_err());
        assert!(PoseArg::parse("a,b,c").is_err());
    }
}
