//! Replica as NICE-SLAM distributes it.
//!
//! A scene folder holds `results/frame000000.jpg …` (colour) and `results/depth000000.png …` (16-bit depth,
//! 6553.5 units per metre), and `traj.txt`: line i is frame i's `camera_to_world` as 16 row-major numbers
//! (OpenCV camera axes, metres). The intrinsics come from `--intrinsics` or from a `cam_params.json` in the scene
//! folder or its parent: `{"camera": {"w": 1200, "h": 680, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5,
//! "scale": 6553.5}}` (`scale`, when present, is the depth scale; `w`/`h`, when present and unlike the depth
//! images' size, scale the intrinsics to it).

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;
use serde::Deserialize;

use super::{
    dataset_err, frame_sizes, intrinsics_of, opencv_to_lernr, parse_numbers, read_text, select,
    ReadOptions, ReadReport, Recording,
};
use crate::core::error::{Error, Result};
use crate::core::trajectory::FrameRecord;

/// NICE-SLAM's Replica depth PNG units per metre.
pub(super) const REPLICA_DEPTH_SCALE: f64 = 6553.5;
/// The file with the camera parameters.
const CAM_PARAMS: &str = "cam_params.json";

#[derive(Debug, Deserialize)]
struct CamParamsFile {
    camera: CamParams,
}

#[derive(Debug, Deserialize)]
struct CamParams {
    w: Option<u32>,
    h: Option<u32>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    scale: Option<f64>,
}

/// Where the intrinsics come from.
enum KSource {
    Given([f64; 4]),
    File(PathBuf, CamParams),
}

pub(super) fn read(src: &Path, opts: &ReadOptions, report: &mut ReadReport) -> Result<Recording> {
    let traj_txt = src.join("traj.txt");
    let text = read_text(
        &traj_txt,
        "traj.txt (one row-major 4x4 camera_to_world of 16 numbers per line)",
    )?;
    let mut lines: Vec<&str> = text.lines().collect();
    while lines.last().is_some_and(|l| l.trim().is_empty()) {
        lines.pop();
    }
    report.listed = lines.len();
    if lines.is_empty() {
        return Err(dataset_err(&traj_txt, None, "lists no poses".into()));
    }
    let results = src.join("results");
    let mut usable = Vec::with_capacity(lines.len());
    for (i, l) in lines.iter().enumerate() {
        let line = i + 1;
        let Some(v) = parse_numbers(l).filter(|v| v.len() == 16) else {
            return Err(dataset_err(
                &traj_txt,
                Some(line),
                format!(
                    "expected 16 numbers (frame {i}'s row-major 4x4 camera_to_world), got '{}'",
                    l.trim()
                ),
            ));
        };
        let pose = opencv_to_lernr(&Matrix4::from_row_slice(&v), &traj_txt, Some(line))?;
        let rgb_path = results.join(format!("frame{i:06}.jpg"));
        let depth_path = results.join(format!("depth{i:06}.png"));
        for path in [&rgb_path, &depth_path] {
            if !path.is_file() {
                return Err(dataset_err(
                    path,
                    None,
                    format!("missing: traj.txt line {line} gives the pose of frame {i}"),
                ));
            }
        }
        usable.push(FrameRecord {
            rgb_path,
            depth_path,
            camera_to_world: pose,
            instance_path: None,
            timestamp_s: None,
        });
    }
    let beyond = frames_beyond(&results, lines.len())?;
    if beyond > 0 {
        report.warn(format!(
            "{} has {beyond} colour frames beyond the {} lines of traj.txt; they have no pose and are ignored",
            results.display(),
            lines.len()
        ));
    }
    let frames = select(usable, src, opts, report)?;

    // cam_params.json gives the depth scale even when --intrinsics overrides its camera.
    let found = find_cam_params(src);
    let scale_file = found.as_ref().ok().map(|(path, p)| (path.clone(), p.scale));
    let source = match opts.intrinsics {
        Some(k) => KSource::Given(k),
        None => {
            let (path, params) = found?;
            KSource::File(path, params)
        }
    };
    let depth_scale = match scale_file {
        Some((_, Some(s))) if s.is_finite() && s > 0.0 => s,
        Some((path, Some(s))) => {
            return Err(dataset_err(
                &path,
                None,
                format!("camera.scale must be a positive number of depth units per metre, got {s}"),
            ))
        }
        _ => REPLICA_DEPTH_SCALE,
    };
    let (size, rgb_size) = frame_sizes(&frames[0], depth_scale)?;
    if let Some(s) = rgb_size {
        report.warn(format!(
            "colour images are {}x{}, depth {}x{}: colour is resized to the depth size on load",
            s.width, s.height, size.0, size.1
        ));
    }
    let k = match source {
        KSource::Given(k) => {
            report.intrinsics_source = "--intrinsics".into();
            k
        }
        KSource::File(path, p) => {
            let k = [p.fx, p.fy, p.cx, p.cy];
            if !(k.iter().all(|v| v.is_finite()) && p.fx > 0.0 && p.fy > 0.0) {
                return Err(dataset_err(
                    &path,
                    None,
                    format!("expected finite fx, fy, cx, cy with positive fx and fy, got {k:?}"),
                ));
            }
            report.intrinsics_source = path.display().to_string();
            match (p.w, p.h) {
                (Some(w), Some(h)) if (w, h) != size && w > 0 && h > 0 => {
                    let (sx, sy) = (size.0 as f64 / w as f64, size.1 as f64 / h as f64);
                    report.warn(format!(
                        "{} describes {w}x{h} images but the depth images are {}x{}: intrinsics scaled to them",
                        path.display(),
                        size.0,
                        size.1
                    ));
                    [k[0] * sx, k[1] * sy, k[2] * sx, k[3] * sy]
                }
                _ => k,
            }
        }
    };
    Ok(Recording {
        intrinsics: intrinsics_of(size, k),
        depth_scale,
        frames,
        rgb_size,
    })
}

/// `cam_params.json` in `src` or its parent, parsed.
fn find_cam_params(src: &Path) -> Result<(PathBuf, CamParams)> {
    let candidates: Vec<PathBuf> = std::iter::once(src.join(CAM_PARAMS))
        .chain(src.parent().map(|p| p.join(CAM_PARAMS)))
        .collect();
    let Some(path) = candidates.iter().find(|p| p.is_file()) else {
        return Err(dataset_err(
            src,
            None,
            format!(
                "no intrinsics: pass --intrinsics fx,fy,cx,cy or place {CAM_PARAMS} in the scene folder or its \
                 parent ({{\"camera\": {{\"w\": 1200, \"h\": 680, \"fx\": 600.0, \"fy\": 600.0, \"cx\": 599.5, \
                 \"cy\": 339.5, \"scale\": 6553.5}}}} for NICE-SLAM's Replica)"
            ),
        ));
    };
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let parsed: CamParamsFile = serde_json::from_str(&text).map_err(|e| {
        dataset_err(
            path,
            Some(e.line()).filter(|&l| l > 0),
            format!(
                "expected {{\"camera\": {{\"w\", \"h\", \"fx\", \"fy\", \"cx\", \"cy\", \"scale\"}}}} \
                 (w, h, scale optional): {e}"
            ),
        )
    })?;
    Ok((path.clone(), parsed.camera))
}

/// How many `frameNNNNNN.jpg` in `results` have an index of `n` or more.
fn frames_beyond(results: &Path, n: usize) -> Result<usize> {
    let entries = std::fs::read_dir(results).map_err(|e| Error::io(results, e))?;
    let mut count = 0;
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(results, e))?;
        let name = entry.file_name();
        let index = name
            .to_str()
            .and_then(|s| s.strip_prefix("frame"))
            .and_then(|s| s.strip_suffix(".jpg"))
            .and_then(|s| s.parse::<usize>().ok());
        if index.is_some_and(|i| i >= n) {
            count += 1;
        }
    }
    Ok(count)
}
