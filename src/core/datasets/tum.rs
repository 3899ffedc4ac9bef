//! The TUM RGB-D benchmark (<https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats>).
//!
//! A recording folder holds `rgb.txt` and `depth.txt` (lines `timestamp filename`), `groundtruth.txt` (lines
//! `timestamp tx ty tz qx qy qz qw`: the colour camera's optical centre in the motion-capture world, OpenCV
//! camera axes, seconds and metres); `#` lines and blank lines are ignored, fields may be separated by spaces,
//! tabs or commas (as the benchmark's `associate.py` allows). Depth PNGs are 16-bit at 5000 units per metre,
//! registered to the colour camera.
//!
//! Colour and depth are associated exactly as `associate.py` (offset 0, max difference 0.02 s): every pair closer
//! than 0.02 s, taken greedily in order of increasing difference while neither image is used yet. The pose at a
//! colour timestamp is interpolated between the two ground-truth samples around it (position linearly, rotation
//! by slerp along the shorter arc) when both are within 0.1 s of it.

use std::path::Path;

use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3};

use super::{
    dataset_err, frame_sizes, intrinsics_of, opencv_to_lernr, parse_numbers, read_text, select,
    ReadOptions, ReadReport, Recording, TumCamera,
};
use crate::core::error::Result;
use crate::core::geometry::pose::Pose;
use crate::core::trajectory::FrameRecord;

/// Depth PNG units per metre.
pub(super) const TUM_DEPTH_SCALE: f64 = 5000.0;
/// Largest |t_rgb − t_depth| of an associated pair, seconds (`associate.py`'s default).
pub(super) const MAX_ASSOCIATION_S: f64 = 0.02;
/// Largest distance in time from a colour image to each of the ground-truth samples around it, seconds.
pub(super) const MAX_GT_GAP_S: f64 = 0.1;
/// Intrinsics used when the camera is unknown: the benchmark's "default" Kinect calibration.
const DEFAULT_K: [f64; 4] = [525.0, 525.0, 319.5, 239.5];
/// The image size the published calibrations are of.
const TUM_SIZE: (u32, u32) = (640, 480);
/// Largest accepted deviation of a ground-truth quaternion's norm from 1.
const QUATERNION_NORM_TOLERANCE: f64 = 1e-2;

/// One line of `rgb.txt` or `depth.txt`.
#[derive(Debug, Clone)]
struct Stamped {
    t: f64,
    name: String,
    line: usize,
}

/// One line of `groundtruth.txt`.
#[derive(Debug, Clone)]
struct GtSample {
    t: f64,
    position: Vector3<f64>,
    rotation: UnitQuaternion<f64>,
    line: usize,
}

pub(super) fn read(src: &Path, opts: &ReadOptions, report: &mut ReadReport) -> Result<Recording> {
    let rgb_txt = src.join("rgb.txt");
    let depth_txt = src.join("depth.txt");
    let gt_txt = src.join("groundtruth.txt");
    let rgb = parse_list(&rgb_txt, "rgb.txt")?;
    let depth = parse_list(&depth_txt, "depth.txt")?;
    let gt = parse_groundtruth(&gt_txt)?;
    report.listed = rgb.len();
    if rgb.is_empty() {
        return Err(dataset_err(&rgb_txt, None, "lists no colour images".into()));
    }
    if gt.is_empty() {
        return Err(dataset_err(&gt_txt, None, "has no pose samples".into()));
    }

    let rgb_t: Vec<f64> = rgb.iter().map(|s| s.t).collect();
    let depth_t: Vec<f64> = depth.iter().map(|s| s.t).collect();
    let matches = associate(&rgb_t, &depth_t, MAX_ASSOCIATION_S);
    report.skip(
        &format!("no depth image within {MAX_ASSOCIATION_S} s"),
        rgb.len() - matches.len(),
    );
    let mut usable = Vec::with_capacity(matches.len());
    for (i, j) in matches {
        match pose_at(&gt, rgb[i].t) {
            Some(pose) => usable.push((i, j, pose)),
            None => report.skip(
                &format!("ground truth does not bracket the timestamp within {MAX_GT_GAP_S} s"),
                1,
            ),
        }
    }
    let kept = select(usable, src, opts, report)?;

    let mut frames = Vec::with_capacity(kept.len());
    for (i, j, (pose_cv, gt_line)) in kept {
        let rgb_path = src.join(&rgb[i].name);
        let depth_path = src.join(&depth[j].name);
        for (path, list, entry) in [
            (&rgb_path, &rgb_txt, &rgb[i]),
            (&depth_path, &depth_txt, &depth[j]),
        ] {
            if !path.is_file() {
                return Err(dataset_err(
                    list,
                    Some(entry.line),
                    format!("lists {}, which is missing", path.display()),
                ));
            }
        }
        frames.push(FrameRecord {
            rgb_path,
            depth_path,
            camera_to_world: opencv_to_lernr(&pose_cv, &gt_txt, Some(gt_line))?,
            instance_path: None,
            timestamp_s: Some(rgb[i].t),
        });
    }

    let (size, rgb_size) = frame_sizes(&frames[0], TUM_DEPTH_SCALE)?;
    if let Some(s) = rgb_size {
        report.warn(format!(
            "colour images are {}x{}, depth {}x{}: colour is resized to the depth size on load",
            s.width, s.height, size.0, size.1
        ));
    }
    let (k, source) = if let Some(k) = opts.intrinsics {
        (k, "--intrinsics".to_string())
    } else if let Some(cam) = opts.tum_camera {
        (k_of(cam), format!("{cam} calibration (--camera)"))
    } else if let Some(cam) = camera_from_folder(src) {
        (k_of(cam), format!("{cam} calibration (folder name)"))
    } else {
        report.warn(format!(
            "the folder name {} names no freiburg1/2/3 camera: using the default intrinsics \
             fx={}, fy={}, cx={}, cy={}; pass --camera or --intrinsics for the calibrated ones",
            src.display(),
            DEFAULT_K[0],
            DEFAULT_K[1],
            DEFAULT_K[2],
            DEFAULT_K[3]
        ));
        (
            DEFAULT_K,
            "default 525.0 525.0 319.5 239.5 (camera unknown)".to_string(),
        )
    };
    if opts.intrinsics.is_none() && size != TUM_SIZE {
        report.warn(format!(
            "the depth images are {}x{}, but the TUM calibrations are of {}x{} images: pass --intrinsics for \
             these",
            size.0, size.1, TUM_SIZE.0, TUM_SIZE.1
        ));
    }
    report.intrinsics_source = source;
    Ok(Recording {
        intrinsics: intrinsics_of(size, k),
        depth_scale: TUM_DEPTH_SCALE,
        frames,
        rgb_size,
    })
}

fn k_of(cam: TumCamera) -> [f64; 4] {
    let (fx, fy, cx, cy) = cam.intrinsics();
    [fx, fy, cx, cy]
}

/// The camera a folder's name (`rgbd_dataset_freiburg1_xyz`) says was used.
fn camera_from_folder(src: &Path) -> Option<TumCamera> {
    let canonical = src.canonicalize().ok();
    let name = canonical
        .as_deref()
        .unwrap_or(src)
        .file_name()?
        .to_string_lossy()
        .to_ascii_lowercase();
    [TumCamera::Fr1, TumCamera::Fr2, TumCamera::Fr3]
        .into_iter()
        .find(|cam| name.contains(cam.name()))
}

/// Non-comment, non-blank lines of a file with their 1-based numbers.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// Parses `rgb.txt`/`depth.txt`: `timestamp filename` per line; timestamps finite and unique.
fn parse_list(path: &Path, name: &str) -> Result<Vec<Stamped>> {
    let text = read_text(path, &format!("{name} (lines 'timestamp filename')"))?;
    let mut out = Vec::new();
    for (line, l) in data_lines(&text) {
        let fields: Vec<&str> = l
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|s| !s.is_empty())
            .collect();
        let t = match fields.as_slice() {
            [t, _] => t.parse::<f64>().ok().filter(|t| t.is_finite()),
            _ => None,
        };
        let Some(t) = t else {
            return Err(dataset_err(
                path,
                Some(line),
                format!("expected 'timestamp filename' (a finite number of seconds and a path), got '{l}'"),
            ));
        };
        out.push(Stamped {
            t,
            name: fields[1].to_string(),
            line,
        });
    }
    let mut order: Vec<usize> = (0..out.len()).collect();
    order.sort_by(|&a, &b| out[a].t.total_cmp(&out[b].t).then(a.cmp(&b)));
    for w in order.windows(2) {
        let (a, b) = (&out[w[0]], &out[w[1]]);
        if a.t == b.t {
            return Err(dataset_err(
                path,
                Some(b.line),
                format!(
                    "timestamp {} is also on line {}; expected one image per timestamp",
                    b.t, a.line
                ),
            ));
        }
    }
    Ok(out)
}

/// Parses `groundtruth.txt`: `timestamp tx ty tz qx qy qz qw`, finite, quaternions of norm 1 ± 0.01
/// (normalised), timestamps increasing.
fn parse_groundtruth(path: &Path) -> Result<Vec<GtSample>> {
    let text = read_text(
        path,
        "groundtruth.txt (lines 'timestamp tx ty tz qx qy qz qw')",
    )?;
    let mut out: Vec<GtSample> = Vec::new();
    for (line, l) in data_lines(&text) {
        let v = parse_numbers(l).filter(|v| v.len() == 8);
        let Some(v) = v else {
            return Err(dataset_err(
                path,
                Some(line),
                format!("expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got '{l}'"),
            ));
        };
        if v.iter().any(|x| !x.is_finite()) {
            return Err(dataset_err(
                path,
                Some(line),
                format!("expected finite numbers, got '{l}'"),
            ));
        }
        let q = Quaternion::new(v[7], v[4], v[5], v[6]);
        let norm = q.norm();
        if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
            return Err(dataset_err(
                path,
                Some(line),
                format!(
                    "quaternion (qx qy qz qw) = ({} {} {} {}) has norm {norm:.4}, expected a unit quaternion",
                    v[4], v[5], v[6], v[7]
                ),
            ));
        }
        if let Some(prev) = out.last() {
            if v[0] <= prev.t {
                return Err(dataset_err(
                    path,
                    Some(line),
                    format!(
                        "timestamp {} is not after the previous sample's {} (line {}); expected samples sorted \
                         by increasing time",
                        v[0], prev.t, prev.line
                    ),
                ));
            }
        }
        out.push(GtSample {
            t: v[0],
            position: Vector3::new(v[1], v[2], v[3]),
            rotation: UnitQuaternion::from_quaternion(q),
            line,
        });
    }
    Ok(out)
}

/// `associate.py`'s matching: indices `(i, j)` of every pair with `|first[i] − second[j]| < max_diff`, accepted
/// greedily by increasing difference (ties by the first's, then the second's time) when neither is used yet;
/// sorted by `first`'s time. Sorted lists and a moving window: O(n log n + pairs).
pub(super) fn associate(first: &[f64], second: &[f64], max_diff: f64) -> Vec<(usize, usize)> {
    let mut a_order: Vec<usize> = (0..first.len()).collect();
    a_order.sort_by(|&x, &y| first[x].total_cmp(&first[y]));
    let mut b_order: Vec<usize> = (0..second.len()).collect();
    b_order.sort_by(|&x, &y| second[x].total_cmp(&second[y]));
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    let mut lo = 0;
    for &i in &a_order {
        let a = first[i];
        while lo < b_order.len() && a - second[b_order[lo]] >= max_diff {
            lo += 1;
        }
        for &j in &b_order[lo..] {
            let b = second[j];
            if b - a >= max_diff {
                break;
            }
            let d = (a - b).abs();
            if d < max_diff {
                pairs.push((d, i, j));
            }
        }
    }
    pairs.sort_by(|x, y| {
        x.0.total_cmp(&y.0)
            .then(first[x.1].total_cmp(&first[y.1]))
            .then(second[x.2].total_cmp(&second[y.2]))
    });
    let mut used_a = vec![false; first.len()];
    let mut used_b = vec![false; second.len()];
    let mut matches = Vec::new();
    for (_, i, j) in pairs {
        if !used_a[i] && !used_b[j] {
            used_a[i] = true;
            used_b[j] = true;
            matches.push((i, j));
        }
    }
    matches.sort_by(|x, y| first[x.0].total_cmp(&first[y.0]));
    matches
}

/// The OpenCV-axes `camera_to_world` at time `t` and the ground-truth line it came from: a sample at exactly `t`,
/// else the interpolation of the consecutive samples `g0 < t < g1` when both are within 0.1 s; `None` otherwise.
fn pose_at(gt: &[GtSample], t: f64) -> Option<(Pose, usize)> {
    let i = gt.partition_point(|g| g.t < t);
    if let Some(g) = gt.get(i).filter(|g| g.t == t) {
        return Some((pose_of(&g.position, &g.rotation), g.line));
    }
    if i == 0 || i == gt.len() {
        return None;
    }
    let (g0, g1) = (&gt[i - 1], &gt[i]);
    if t - g0.t > MAX_GT_GAP_S || g1.t - t > MAX_GT_GAP_S {
        return None;
    }
    let s = (t - g0.t) / (g1.t - g0.t);
    let position = g0.position + (g1.position - g0.position) * s;
    Some((
        pose_of(&position, &slerp(&g0.rotation, &g1.rotation, s)),
        g0.line,
    ))
}

/// Spherical interpolation from `q0` (s = 0) to `q1` (s = 1) along the shorter arc (`q` and `−q` are the same
/// rotation); normalised linear interpolation where the two are too close for slerp's formula.
pub(super) fn slerp(
    q0: &UnitQuaternion<f64>,
    q1: &UnitQuaternion<f64>,
    s: f64,
) -> UnitQuaternion<f64> {
    let q1 = if q0.coords.dot(&q1.coords) < 0.0 {
        UnitQuaternion::new_unchecked(-q1.into_inner())
    } else {
        *q1
    };
    q0.try_slerp(&q1, s, 1e-12)
        .unwrap_or_else(|| q0.nlerp(&q1, s))
}

fn pose_of(position: &Vector3<f64>, rotation: &UnitQuaternion<f64>) -> Pose {
    let mut pose = Matrix4::identity();
    pose.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(rotation.to_rotation_matrix().matrix());
    pose.fixed_view_mut::<3, 1>(0, 3).copy_from(position);
    pose
}
