use std::fs;
use std::path::{Path, PathBuf};

use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::tum::{associate, slerp};
use super::*;

pub(super) fn write_rgb(path: &Path, w: u32, h: u32) {
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    RgbImage::from_pixel(w, h, image::Rgb([200, 100, 50]))
        .save(path)
        .unwrap();
}

pub(super) fn write_depth(path: &Path, w: u32, h: u32, value: u16) {
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    ImageBuffer::<Luma<u16>, Vec<u16>>::from_pixel(w, h, Luma([value]))
        .save(path)
        .unwrap();
}

/// A TUM folder named `name` with the given listings; every listed image is written (8 × 6).
fn tum_folder(name: &str, rgb: &str, depth: &str, gt: &str) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join(name);
    fs::create_dir_all(&src).unwrap();
    fs::write(src.join("rgb.txt"), rgb).unwrap();
    fs::write(src.join("depth.txt"), depth).unwrap();
    fs::write(src.join("groundtruth.txt"), gt).unwrap();
    for (list, is_depth) in [(rgb, false), (depth, true)] {
        for l in list
            .lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        {
            if let Some(file) = l.split_whitespace().nth(1) {
                if is_depth {
                    write_depth(&src.join(file), 8, 6, 5000);
                } else {
                    write_rgb(&src.join(file), 8, 6);
                }
            }
        }
    }
    (tmp, src)
}

fn list(prefix: &str, stamps: &[f64]) -> String {
    let mut s = format!("# {prefix} images\n# file: 'test.bag'\n# timestamp filename\n");
    for t in stamps {
        s += &format!("{t:.6} {prefix}/{t:.6}.png\n");
    }
    s
}

const GT_HEADER: &str = "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n";

fn read_tum(src: &Path, opts: &ReadOptions) -> Result<(Trajectory, ReadReport)> {
    read_recording(DatasetFormat::Tum, src, opts)
}

pub(super) fn err_text(r: Result<(Trajectory, ReadReport)>) -> String {
    r.expect_err("expected an error").to_string()
}

#[test]
fn association_is_greedy_by_difference_not_nearest() {
    // a1's nearest depth is b1 (0.010), but a2 is closer to b1 (0.005): a2 takes b1, a1 falls back to b2.
    let m = associate(&[1.0, 1.015], &[1.010, 0.985], 0.02);
    assert_eq!(m, vec![(0, 1), (1, 0)]);
    // Two colour stamps competing for one depth: the closer wins, the other is unmatched.
    assert_eq!(associate(&[1.0, 1.012], &[1.010], 0.02), vec![(1, 0)]);
    // Strictly below max_difference, as associate.py.
    assert!(associate(&[1.0], &[1.5], 0.5).is_empty());
}

#[test]
fn association_matches_brute_force_and_scales() {
    let mut state = 12345u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let a: Vec<f64> = (0..300).map(|_| 10.0 * next()).collect();
    let b: Vec<f64> = (0..300).map(|_| 10.0 * next()).collect();
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            if (x - y).abs() < 0.02 {
                pairs.push(((x - y).abs(), i, j));
            }
        }
    }
    pairs.sort_by(|p, q| p.0.total_cmp(&q.0).then(a[p.1].total_cmp(&a[q.1])));
    let (mut ua, mut ub, mut expected) = (vec![false; 300], vec![false; 300], Vec::new());
    for (_, i, j) in pairs {
        if !ua[i] && !ub[j] {
            (ua[i], ub[j]) = (true, true);
            expected.push((i, j));
        }
    }
    expected.sort_by(|p, q| a[p.0].total_cmp(&a[q.0]));
    assert_eq!(associate(&a, &b, 0.02), expected);
    // 10,000 frames at 30 Hz with depth 5 ms later: all matched.
    let rgb: Vec<f64> = (0..10_000).map(|i| i as f64 / 30.0).collect();
    let depth: Vec<f64> = rgb.iter().rev().map(|t| t + 0.005).collect();
    let start = std::time::Instant::now();
    let m = associate(&rgb, &depth, 0.02);
    assert_eq!(m.len(), 10_000);
    assert!(m.iter().all(|&(i, j)| j == 9_999 - i));
    assert!(start.elapsed().as_secs_f64() < 2.0);
}

#[test]
fn tum_interpolates_position_and_slerps_along_the_shorter_arc() {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    // 90° about OpenCV y (a yaw), written as -q: the shorter arc is still +45° at the midpoint.
    let gt = format!(
        "{GT_HEADER}0.0 0 0 0 0 0 0 1\n0.1 1 2 3 0 {} 0 {}\n",
        -h, -h
    );
    let (_tmp, src) = tum_folder(
        "rgbd_dataset_freiburg1_xyz",
        &list("rgb", &[0.0, 0.05]),
        &list("depth", &[0.001, 0.051]),
        &gt,
    );
    let (traj, report) = read_tum(&src, &ReadOptions::default()).unwrap();
    assert_eq!((report.listed, report.read), (2, 2));
    assert!(report.skipped.is_empty(), "{:?}", report.skipped);
    assert_eq!(
        report.intrinsics_source,
        "freiburg1 calibration (folder name)"
    );
    assert_eq!(
        (
            traj.intrinsics.width,
            traj.intrinsics.height,
            traj.intrinsics.fx,
            traj.intrinsics.cy
        ),
        (8, 6, 517.3, 255.3)
    );
    assert_eq!(traj.depth_scale, 5000.0);
    assert_eq!(traj.world_up, None);
    assert_eq!(traj.frames[1].timestamp_s, Some(0.05));
    // Identity OpenCV pose: the lernr camera looks along world +z, its y axis is world -y.
    let p0 = traj.frames[0].camera_to_world;
    let r0: Matrix3<f64> = p0.fixed_view::<3, 3>(0, 0).into_owned();
    assert!((r0 * Vector3::new(0.0, 0.0, -1.0) - Vector3::z()).norm() < 1e-12);
    assert!((r0 * Vector3::y() + Vector3::y()).norm() < 1e-12);
    let p1 = traj.frames[1].camera_to_world;
    assert!((p1.fixed_view::<3, 1>(0, 3) - Vector3::new(0.5, 1.0, 1.5)).norm() < 1e-12);
    let half = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_4);
    let expected =
        half.to_rotation_matrix().matrix() * Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    assert!((p1.fixed_view::<3, 3>(0, 0) - expected).abs().max() < 1e-9);
    // The frame loads: 8x6, depth 5000 units = 1 m.
    let frame = traj.load_frame(1).unwrap();
    assert_eq!((frame.width, frame.height), (8, 6));
    assert!((frame.depth_m[0] - 1.0).abs() < 1e-6);
}

#[test]
fn slerp_takes_the_shorter_arc_and_handles_equal_rotations() {
    let a = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.2);
    let b = UnitQuaternion::new_unchecked(
        -UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.6).into_inner(),
    );
    assert!(
        (slerp(&a, &b, 0.5).angle_to(&UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.4)))
            < 1e-12
    );
    assert!(slerp(&a, &a, 0.3).angle_to(&a) < 1e-12);
}

#[test]
fn tum_skips_frames_the_ground_truth_does_not_bracket() {
    let gt = format!("{GT_HEADER}1.0 0 0 0 0 0 0 1\n1.3 0 0 0 0 0 0 1\n");
    let stamps = [0.9, 1.0, 1.15, 1.29, 1.5];
    let (_tmp, src) = tum_folder("scene", &list("rgb", &stamps), &list("depth", &stamps), &gt);
    let (traj, report) = read_tum(&src, &ReadOptions::default()).unwrap();
    assert_eq!(traj.len(), 1);
    assert_eq!(traj.frames[0].timestamp_s, Some(1.0));
    assert_eq!(
        report.skipped,
        vec![(
            "ground truth does not bracket the timestamp within 0.1 s".to_string(),
            4
        )]
    );
    // No calibration known from the folder name: default intrinsics, with a warning.
    assert_eq!(traj.intrinsics.fx, 525.0);
    assert!(report
        .warnings
        .iter()
        .any(|w| w.contains("default intrinsics")));
}

#[test]
fn tum_counts_unmatched_rgb_and_explains_an_empty_result() {
    let gt = format!("{GT_HEADER}1.0 0 0 0 0 0 0 1\n1.05 0 0 0 0 0 0 1\n");
    let (_tmp, src) = tum_folder(
        "s",
        &list("rgb", &[1.0, 1.012, 3.0]),
        &list("depth", &[1.010]),
        &gt,
    );
    let opts = ReadOptions {
        tum_camera: Some(TumCamera::Fr3),
        ..ReadOptions::default()
    };
    let (traj, report) = read_tum(&src, &opts).unwrap();
    assert_eq!(traj.frames[0].timestamp_s, Some(1.012));
    assert_eq!(
        report.skipped,
        vec![("no depth image within 0.02 s".to_string(), 2)]
    );
    assert_eq!(report.intrinsics_source, "freiburg3 calibration (--camera)");
    assert_eq!(traj.intrinsics.fy, 539.2);

    let gt = format!("{GT_HEADER}5.0 0 0 0 0 0 0 1\n");
    let (_tmp, src) = tum_folder(
        "s",
        &list("rgb", &[1.0, 2.0]),
        &list("depth", &[1.0, 2.5]),
        &gt,
    );
    let text = err_text(read_tum(&src, &opts));
    assert!(
        text.contains("no usable frame among the 2 listed"),
        "{text}"
    );
    assert!(text.contains("1 × no depth image within 0.02 s"), "{text}");
    assert!(text.contains("1 × ground truth does not bracket"), "{text}");
}

#[test]
fn tum_parse_errors_name_file_and_line() {
    let gt = format!("{GT_HEADER}0.0 0 0 0 0 0 0 1\n");
    let rgb = "# colour\n\n0.0 rgb/0.png\n1.0\n";
    let (_tmp, src) = tum_folder("s", rgb, &list("depth", &[0.0]), &gt);
    let text = err_text(read_tum(&src, &ReadOptions::default()));
    assert!(
        text.contains("rgb.txt:4: expected 'timestamp filename'") && text.contains("'1.0'"),
        "{text}"
    );

    let gt = format!("{GT_HEADER}0.0 0 0 0 0 0 0 1\n0.1 0 0 x 0 0 0 1\n");
    let (_tmp, src) = tum_folder("s", &list("rgb", &[0.0]), &list("depth", &[0.0]), &gt);
    let text = err_text(read_tum(&src, &ReadOptions::default()));
    assert!(
        text.contains("groundtruth.txt:4: expected 8 numbers"),
        "{text}"
    );

    let gt = format!("{GT_HEADER}0.2 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n");
    let (_tmp, src) = tum_folder("s", &list("rgb", &[0.0]), &list("depth", &[0.0]), &gt);
    let text = err_text(read_tum(&src, &ReadOptions::default()));
    assert!(
        text.contains("groundtruth.txt:4: timestamp 0.1 is not after"),
        "{text}"
    );
}

#[test]
fn tum_refuses_a_non_unit_quaternion() {
    let gt = format!("{GT_HEADER}0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 0.9\n");
    let (_tmp, src) = tum_folder("s", &list("rgb", &[0.0]), &list("depth", &[0.0]), &gt);
    let text = err_text(read_tum(&src, &ReadOptions::default()));
    assert!(
        text.contains("groundtruth.txt:4") && text.contains("norm 0.9000"),
        "{text}"
    );
    // Within 1e-2 it is normalised.
    let gt = format!("{GT_HEADER}0.0 0 0 0 0 0 0 1.005\n");
    let (_tmp, src) = tum_folder("s", &list("rgb", &[0.0]), &list("depth", &[0.0]), &gt);
    assert!(read_tum(&src, &ReadOptions::default()).is_ok());
}

#[test]
fn tum_missing_listing_and_8_bit_depth_are_refused() {
    let gt = format!("{GT_HEADER}0.0 0 0 0 0 0 0 1\n");
    let (_tmp, src) = tum_folder("s", &list("rgb", &[0.0]), &list("depth", &[0.0]), &gt);
    fs::remove_file(src.join("rgb.txt")).unwrap();
    let text = err_text(read_tum(&src, &ReadOptions::default()));
    assert!(text.contains("rgb.txt: missing"), "{text}");

    let (_tmp, src) = tum_folder("s", &list("rgb", &[0.0]), &list("depth", &[0.0]), &gt);
    GrayImage::from_pixel(8, 6, Luma([7]))
        .save(src.join("depth/0.000000.png"))
        .unwrap();
    let text = err_text(read_tum(&src, &ReadOptions::default()));
    assert!(
        text.contains("depth/0.000000.png") && text.contains("16-bit single-channel PNG"),
        "{text}"
    );
    assert!(text.contains("L8"), "{text}");
}
