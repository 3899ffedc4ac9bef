//! A ScanNet scene exported by SensReader (`python reader.py --export_color_images --export_depth_images
//! --export_poses --export_intrinsics`).
//!
//! The scene folder holds `color/N.jpg` (1296 × 968), `depth/N.png` (640 × 480, 16-bit millimetres),
//! `pose/N.txt` (4 lines of 4 numbers: `camera_to_world`, OpenCV camera axes, metres; `-inf`/`nan` where
//! tracking was lost) and `intrinsic/intrinsic_depth.txt`, `intrinsic/intrinsic_color.txt` (4 × 4 matrices,
//! `fx = m00, fy = m11, cx = m02, cy = m12`). N is an unpadded frame number; frames are taken in numeric order.
//! The colour is resized to the depth size on load ([`crate::core::trajectory::Trajectory::rgb_size`]).

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;

use super::{
    dataset_err, frame_sizes, intrinsics_of, opencv_to_lernr, parse_numbers, read_text, select,
    ReadOptions, ReadReport, Recording,
};
use crate::core::error::{Error, Result};
use crate::core::trajectory::FrameRecord;

/// ScanNet depth PNG units per metre (millimetres).
pub(super) const SCANNET_DEPTH_SCALE: f64 = 1000.0;

pub(super) fn read(src: &Path, opts: &ReadOptions, report: &mut ReadReport) -> Result<Recording> {
    let color_dir = src.join("color");
    let stems = list_colour(&color_dir, report)?;
    report.listed = stems.len();
    if stems.is_empty() {
        return Err(dataset_err(
            &color_dir,
            None,
            "holds no colour images N.jpg (N a frame number)".into(),
        ));
    }
    let mut usable = Vec::with_capacity(stems.len());
    for (stem, rgb_name) in &stems {
        let depth_path = src.join("depth").join(format!("{stem}.png"));
        let pose_path = src.join("pose").join(format!("{stem}.txt"));
        if !depth_path.is_file() {
            report.skip("no depth image", 1);
            continue;
        }
        if !pose_path.is_file() {
            report.skip("no pose file", 1);
            continue;
        }
        let text = std::fs::read_to_string(&pose_path).map_err(|e| Error::io(&pose_path, e))?;
        let pose_cv = parse_matrix4(&pose_path, &text, "camera_to_world")?;
        if pose_cv.iter().any(|v| !v.is_finite()) {
            report.skip("pose has non-finite entries", 1);
            continue;
        }
        usable.push(FrameRecord {
            rgb_path: color_dir.join(rgb_name),
            depth_path,
            camera_to_world: opencv_to_lernr(&pose_cv, &pose_path, None)?,
            instance_path: None,
            timestamp_s: None,
        });
    }
    let frames = select(usable, src, opts, report)?;

    let (size, rgb_size) = frame_sizes(&frames[0], SCANNET_DEPTH_SCALE)?;
    let depth_k = src.join("intrinsic").join("intrinsic_depth.txt");
    let color_k = src.join("intrinsic").join("intrinsic_color.txt");
    let k = if let Some(k) = opts.intrinsics {
        report.intrinsics_source = "--intrinsics".into();
        k
    } else if depth_k.is_file() {
        report.intrinsics_source = "intrinsic/intrinsic_depth.txt".into();
        read_k(&depth_k)?
    } else if color_k.is_file() {
        let k = read_k(&color_k)?;
        let (cw, ch) = rgb_size.map_or(size, |s| (s.width, s.height));
        let (sx, sy) = (size.0 as f64 / cw as f64, size.1 as f64 / ch as f64);
        report.intrinsics_source = if (cw, ch) == size {
            "intrinsic/intrinsic_color.txt".into()
        } else {
            format!(
                "intrinsic/intrinsic_color.txt scaled from {cw}x{ch} to {}x{}",
                size.0, size.1
            )
        };
        [k[0] * sx, k[1] * sy, k[2] * sx, k[3] * sy]
    } else {
        return Err(dataset_err(
            &depth_k,
            None,
            "missing, and so is intrinsic_color.txt: pass --intrinsics fx,fy,cx,cy (of the depth frames) or \
             export the intrinsics with SensReader (--export_intrinsics)"
                .into(),
        ));
    };
    Ok(Recording {
        intrinsics: intrinsics_of(size, k),
        depth_scale: SCANNET_DEPTH_SCALE,
        frames,
        rgb_size,
    })
}

/// `(stem, file name)` of every `color/N.jpg`, in numeric order of N; other `.jpg` names are counted in a
/// warning.
fn list_colour(color_dir: &Path, report: &mut ReadReport) -> Result<Vec<(String, PathBuf)>> {
    if !color_dir.is_dir() {
        return Err(dataset_err(
            color_dir,
            None,
            "missing: expected a folder of colour images N.jpg (SensReader's export)".into(),
        ));
    }
    let entries = std::fs::read_dir(color_dir).map_err(|e| Error::io(color_dir, e))?;
    let mut numbered: Vec<(u64, String, PathBuf)> = Vec::new();
    let mut other = 0usize;
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(color_dir, e))?;
        let path = PathBuf::from(entry.file_name());
        let is_jpg = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("jpg"));
        if !is_jpg {
            continue;
        }
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        match stem.parse::<u64>() {
            Ok(n) => numbered.push((n, stem.to_string(), path.clone())),
            Err(_) => other += 1,
        }
    }
    if other > 0 {
        report.warn(format!(
            "{} has {other} .jpg files not named N.jpg (N a frame number); they are ignored",
            color_dir.display()
        ));
    }
    numbered.sort();
    Ok(numbered
        .into_iter()
        .map(|(_, stem, name)| (stem, name))
        .collect())
}

/// A 4 × 4 matrix written as 4 lines of 4 numbers (blank lines ignored); entries may be non-finite.
fn parse_matrix4(path: &Path, text: &str, what: &str) -> Result<Matrix4<f64>> {
    let mut rows: Vec<Vec<f64>> = Vec::with_capacity(4);
    let mut last_line = 0;
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let line = i + 1;
        last_line = line;
        if rows.len() == 4 {
            return Err(dataset_err(
                path,
                Some(line),
                format!(
                    "expected a {what} 4x4 matrix of 4 lines, got a fifth: '{}'",
                    l.trim()
                ),
            ));
        }
        match parse_numbers(l).filter(|v| v.len() == 4) {
            Some(v) => rows.push(v),
            None => {
                return Err(dataset_err(
                    path,
                    Some(line),
                    format!(
                        "expected 4 numbers (row {} of the {what} 4x4 matrix), got '{}'",
                        rows.len() + 1,
                        l.trim()
                    ),
                ))
            }
        }
    }
    if rows.len() != 4 {
        return Err(dataset_err(
            path,
            (last_line > 0).then_some(last_line),
            format!(
                "expected a {what} 4x4 matrix of 4 lines of 4 numbers, got {} lines",
                rows.len()
            ),
        ));
    }
    let flat: Vec<f64> = rows.concat();
    Ok(Matrix4::from_row_slice(&flat))
}

/// `fx, fy, cx, cy` of an intrinsics matrix file.
fn read_k(path: &Path) -> Result<[f64; 4]> {
    let text = read_text(path, "a 4x4 intrinsics matrix")?;
    let m = parse_matrix4(path, &text, "intrinsics")?;
    let k = [m[(0, 0)], m[(1, 1)], m[(0, 2)], m[(1, 2)]];
    if !(k.iter().all(|v| v.is_finite()) && k[0] > 0.0 && k[1] > 0.0) {
        return Err(dataset_err(
            path,
            None,
            format!("expected finite fx = m00, fy = m11, cx = m02, cy = m12 with positive fx and fy, got {k:?}"),
        ));
    }
    Ok(k)
}
