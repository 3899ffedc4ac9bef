//! Readers of public RGB-D recordings into an in-memory [`Trajectory`]: the TUM RGB-D benchmark, Replica as
//! NICE-SLAM distributes it, and ScanNet scenes exported by SensReader.
//!
//! Conventions:
//! - Every format stores `camera_to_world` with OpenCV camera axes (x right, y down, z forward); lernr uses
//!   OpenGL axes (x right, y up, looking along −z), so each pose becomes
//!   `camera_to_world_opencv · diag(1, −1, −1, 1)`. The world frame is the recording's own (metres); which way is
//!   up is decided elsewhere, so [`Trajectory::world_up`] is left `None`.
//! - Frame paths point into the source folder (joined to it), and [`Trajectory::root`] is the source folder:
//!   nothing is copied.
//! - The intrinsics are those of the depth image (its size read from the first kept frame's header); a colour
//!   image of another size is resized to it on load ([`Trajectory::rgb_size`]). Lens distortion is ignored.
//! - Depth must be 16-bit single-channel PNG; 8-bit depth is refused.
//!
//! After each format's own skipping (unmatched timestamps, missing poses, lost tracking) every
//! [`ReadOptions::every`]-th usable frame is kept (indices 0, N, 2N, …), then at most
//! [`ReadOptions::max_frames`]; what was dropped and why is in the [`ReadReport`].

mod replica;
mod scannet;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_formats;
mod tum;

use std::fmt;
use std::path::Path;

use image::ImageDecoder;
use nalgebra::Matrix4;
use serde::Serialize;

use crate::core::error::{Error, Result};
use crate::core::geometry::pose::{validate_rigid, Pose};
use crate::core::geometry::Intrinsics;
use crate::core::trajectory::{FrameRecord, ImageSize, Trajectory};

/// The layout of a recording. Serialised (and displayed) as `tum`, `replica`, `scannet`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetFormat {
    /// TUM RGB-D benchmark: `rgb.txt`, `depth.txt`, `groundtruth.txt`; depth at 5000 units per metre.
    Tum,
    /// Replica as NICE-SLAM distributes it: `results/frameNNNNNN.jpg`, `results/depthNNNNNN.png`, `traj.txt`.
    Replica,
    /// A ScanNet scene exported by SensReader: `color/`, `depth/`, `pose/`, `intrinsic/`.
    Scannet,
}

impl std::str::FromStr for DatasetFormat {
    type Err = String;
    /// `tum`, `replica` or `scannet` (case-insensitive).
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "tum" => Ok(DatasetFormat::Tum),
            "replica" => Ok(DatasetFormat::Replica),
            "scannet" => Ok(DatasetFormat::Scannet),
            _ => Err(format!(
                "unknown dataset format {s:?} (expected tum, replica or scannet)"
            )),
        }
    }
}

impl fmt::Display for DatasetFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DatasetFormat::Tum => "tum",
            DatasetFormat::Replica => "replica",
            DatasetFormat::Scannet => "scannet",
        })
    }
}

/// The three Kinect cameras of the TUM RGB-D benchmark (recordings `rgbd_dataset_freiburgN_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TumCamera {
    /// `freiburg1` (fr1).
    Fr1,
    /// `freiburg2` (fr2).
    Fr2,
    /// `freiburg3` (fr3).
    Fr3,
}

impl TumCamera {
    /// The published colour-camera calibration `(fx, fy, cx, cy)` in pixels of the 640 × 480 images (the ROS
    /// default rectified values of the benchmark's page). Distortion coefficients are ignored.
    pub fn intrinsics(&self) -> (f64, f64, f64, f64) {
        match self {
            TumCamera::Fr1 => (517.3, 516.5, 318.6, 255.3),
            TumCamera::Fr2 => (520.9, 521.0, 325.1, 249.7),
            TumCamera::Fr3 => (535.4, 539.2, 320.1, 247.6),
        }
    }

    /// `freiburg1`, `freiburg2` or `freiburg3`.
    pub fn name(&self) -> &'static str {
        match self {
            TumCamera::Fr1 => "freiburg1",
            TumCamera::Fr2 => "freiburg2",
            TumCamera::Fr3 => "freiburg3",
        }
    }
}

impl std::str::FromStr for TumCamera {
    type Err = String;
    /// `fr1`/`freiburg1`, `fr2`/`freiburg2`, `fr3`/`freiburg3` (case-insensitive).
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "fr1" | "freiburg1" => Ok(TumCamera::Fr1),
            "fr2" | "freiburg2" => Ok(TumCamera::Fr2),
            "fr3" | "freiburg3" => Ok(TumCamera::Fr3),
            _ => Err(format!(
                "unknown TUM camera {s:?} (expected fr1, fr2, fr3, freiburg1, freiburg2 or freiburg3)"
            )),
        }
    }
}

impl fmt::Display for TumCamera {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// How to read a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadOptions {
    /// Keep every N-th usable frame (indices 0, N, 2N, …); at least 1.
    pub every: usize,
    /// At most this many frames, after `every`; at least 1 when given.
    pub max_frames: Option<usize>,
    /// Metres; recorded in [`Trajectory::max_depth_m`] (readings beyond it load as "no reading").
    pub max_depth_m: Option<f64>,
    /// `fx, fy, cx, cy` in pixels of the depth frames as loaded; overrides what the recording says.
    pub intrinsics: Option<[f64; 4]>,
    /// The TUM camera whose calibration to use (else taken from the folder name).
    pub tum_camera: Option<TumCamera>,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions {
            every: 1,
            max_frames: None,
            max_depth_m: None,
            intrinsics: None,
            tum_camera: None,
        }
    }
}

/// What [`read_recording`] did (serialised as JSON by `lernr import`'s report).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReadReport {
    pub format: DatasetFormat,
    /// Frames the recording lists (TUM: lines of `rgb.txt`; Replica: lines of `traj.txt`; ScanNet: `color/N.jpg`).
    pub listed: usize,
    /// Frames kept in the trajectory.
    pub read: usize,
    /// Why frames were left out, with counts, in the order the reasons first occurred.
    pub skipped: Vec<(String, usize)>,
    /// Things worth knowing (default intrinsics, frames without a pose, resized colour); also logged.
    pub warnings: Vec<String>,
    /// Where the intrinsics came from (`--intrinsics`, `cam_params.json`, `intrinsic/intrinsic_depth.txt`, …).
    pub intrinsics_source: String,
}

impl ReadReport {
    fn new(format: DatasetFormat) -> Self {
        ReadReport {
            format,
            listed: 0,
            read: 0,
            skipped: Vec::new(),
            warnings: Vec::new(),
            intrinsics_source: String::new(),
        }
    }

    /// Counts `n` frames left out for `reason`.
    fn skip(&mut self, reason: &str, n: usize) {
        if n == 0 {
            return;
        }
        match self.skipped.iter_mut().find(|(r, _)| r == reason) {
            Some((_, count)) => *count += n,
            None => self.skipped.push((reason.to_string(), n)),
        }
    }

    fn warn(&mut self, msg: String) {
        tracing::warn!("{msg}");
        self.warnings.push(msg);
    }
}

/// Reads the recording in `src` (laid out as `format` says) into a trajectory whose frames point at its files.
///
/// Errors name the file (and the 1-based line) at fault: a missing listing, an unparsable line, a pose that is
/// not rigid, 8-bit depth, no usable frame (with the count of each reason). Bad options are
/// [`Error::Config`].
pub fn read_recording(
    format: DatasetFormat,
    src: &Path,
    opts: &ReadOptions,
) -> Result<(Trajectory, ReadReport)> {
    check_options(opts)?;
    if !src.is_dir() {
        return Err(dataset_err(
            src,
            None,
            format!("expected a folder holding a {format} recording"),
        ));
    }
    let mut report = ReadReport::new(format);
    let recording = match format {
        DatasetFormat::Tum => tum::read(src, opts, &mut report)?,
        DatasetFormat::Replica => replica::read(src, opts, &mut report)?,
        DatasetFormat::Scannet => scannet::read(src, opts, &mut report)?,
    };
    report.read = recording.frames.len();
    let trajectory = Trajectory {
        root: src.to_path_buf(),
        intrinsics: recording.intrinsics,
        depth_scale: recording.depth_scale,
        frames: recording.frames,
        world_up: None,
        world_up_estimate: None,
        rgb_size: recording.rgb_size,
        max_depth_m: opts.max_depth_m,
    };
    Ok((trajectory, report))
}

/// What a format reader hands back.
struct Recording {
    intrinsics: Intrinsics,
    depth_scale: f64,
    frames: Vec<FrameRecord>,
    rgb_size: Option<ImageSize>,
}

fn check_options(opts: &ReadOptions) -> Result<()> {
    if opts.every == 0 {
        return Err(Error::Config(
            "every must be at least 1 (keep every N-th frame)".into(),
        ));
    }
    if opts.max_frames == Some(0) {
        return Err(Error::Config("max_frames must be at least 1".into()));
    }
    if let Some(m) = opts.max_depth_m {
        if !(m.is_finite() && m > 0.0) {
            return Err(Error::Config(format!(
                "max_depth_m must be a positive number of metres, got {m}"
            )));
        }
    }
    if let Some([fx, fy, cx, cy]) = opts.intrinsics {
        if !([fx, fy, cx, cy].iter().all(|v| v.is_finite()) && fx > 0.0 && fy > 0.0) {
            return Err(Error::Config(format!(
                "intrinsics must be finite fx,fy,cx,cy with positive fx and fy, got {fx},{fy},{cx},{cy}"
            )));
        }
    }
    Ok(())
}

/// Keeps every `every`-th usable frame, then at most `max_frames`, counting what is dropped; refuses an empty
/// result, saying why each frame was left out.
fn select<T>(
    usable: Vec<T>,
    src: &Path,
    opts: &ReadOptions,
    report: &mut ReadReport,
) -> Result<Vec<T>> {
    if usable.is_empty() {
        let reasons: Vec<String> = report
            .skipped
            .iter()
            .map(|(reason, n)| format!("{n} × {reason}"))
            .collect();
        return Err(dataset_err(
            src,
            None,
            format!(
                "no usable frame among the {} listed{}",
                report.listed,
                if reasons.is_empty() {
                    String::new()
                } else {
                    format!(": {}", reasons.join(", "))
                }
            ),
        ));
    }
    let total = usable.len();
    let mut kept: Vec<T> = usable.into_iter().step_by(opts.every).collect();
    report.skip(&format!("--every {}", opts.every), total - kept.len());
    if let Some(max) = opts.max_frames {
        if kept.len() > max {
            report.skip("--max-frames", kept.len() - max);
            kept.truncate(max);
        }
    }
    Ok(kept)
}

/// Converts an OpenCV-axes `camera_to_world` into lernr's OpenGL axes and checks it is rigid; `path`/`line` name
/// where the pose came from.
fn opencv_to_lernr(pose_cv: &Pose, path: &Path, line: Option<usize>) -> Result<Pose> {
    let pose = pose_cv * Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
    validate_rigid(&pose).map_err(|e| {
        let msg = match e {
            Error::Pose(m) => m,
            other => other.to_string(),
        };
        dataset_err(
            path,
            line,
            format!("expected a rigid camera_to_world transform: {msg}"),
        )
    })?;
    Ok(pose)
}

fn dataset_err(path: &Path, line: Option<usize>, msg: String) -> Error {
    Error::Dataset {
        path: path.to_path_buf(),
        line,
        msg,
    }
}

/// Numbers separated by whitespace or commas; `None` if any token is not a number.
fn parse_numbers(text: &str) -> Option<Vec<f64>> {
    text.split(|c: char| c == ',' || c.is_whitespace())
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<f64>().ok())
        .collect()
}

/// Reads a text file, naming it when it is missing.
fn read_text(path: &Path, what: &str) -> Result<String> {
    if !path.is_file() {
        return Err(dataset_err(path, None, format!("missing: expected {what}")));
    }
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

/// Size of a depth image, after checking from its header that it is a 16-bit single-channel PNG.
fn depth_png_size(path: &Path, depth_scale: f64) -> Result<(u32, u32)> {
    if !path.is_file() {
        return Err(dataset_err(path, None, "missing depth image".into()));
    }
    let reader = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| Error::io(path, e))?;
    let decoder = reader.into_decoder().map_err(|e| {
        dataset_err(
            path,
            None,
            format!("cannot read the depth image's header (expected a 16-bit PNG): {e}"),
        )
    })?;
    let color = decoder.color_type();
    if color != image::ColorType::L16 {
        return Err(dataset_err(
            path,
            None,
            format!(
                "depth must be a 16-bit single-channel PNG ({depth_scale} units per metre), got {color:?}; \
                 8-bit depth has lost its precision and cannot be used"
            ),
        ));
    }
    Ok(decoder.dimensions())
}

/// Size of a colour image from its header.
fn image_size(path: &Path) -> Result<(u32, u32)> {
    if !path.is_file() {
        return Err(dataset_err(path, None, "missing colour image".into()));
    }
    image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| Error::io(path, e))?
        .into_dimensions()
        .map_err(|e| crate::core::image::image_error(path, e))
}

/// The first kept frame's depth size (checked 16-bit), and the colour size when it differs (resized on load).
fn frame_sizes(first: &FrameRecord, depth_scale: f64) -> Result<((u32, u32), Option<ImageSize>)> {
    let depth = depth_png_size(&first.depth_path, depth_scale)?;
    let rgb = image_size(&first.rgb_path)?;
    for (path, (w, h)) in [(&first.depth_path, depth), (&first.rgb_path, rgb)] {
        crate::core::image::check_image_size(w as u64, h as u64)
            .map_err(|msg| dataset_err(path, None, msg))?;
    }
    let rgb_size = (rgb != depth).then_some(ImageSize {
        width: rgb.0,
        height: rgb.1,
    });
    Ok((depth, rgb_size))
}

/// Intrinsics of a `w × h` frame from `fx, fy, cx, cy`.
fn intrinsics_of((w, h): (u32, u32), [fx, fy, cx, cy]: [f64; 4]) -> Intrinsics {
    Intrinsics {
        width: w,
        height: h,
        fx,
        fy,
        cx,
        cy,
    }
}
