//! The `lernr-trajectory/1` format: RGB-D frames with camera poses.
//!
//! A folder holding `trajectory.json`:
//! ```json
//! { "format": "lernr-trajectory/1",
//!   "intrinsics": { "width": 128, "height": 128, "fx": 64.0, "fy": 64.0, "cx": 64.0, "cy": 64.0 },
//!   "depth_scale": 1000.0,
//!   "frames": [ { "rgb": "rgb/000000.png", "depth": "depth/000000.png",
//!                 "camera_to_world": [16 numbers, row-major 4x4] } ] }
//! ```
//! A frame may also name `"instance"`: a 16-bit PNG of object instance ids (simulated trajectories; see
//! `sim::raster` for the ids).
//! RGB: 8-bit PNG or JPEG. Depth: 16-bit PNG, `depth_scale` units per metre, 0 = no reading, planar (along -z).
//! Either may instead be a NumPy `.npy` file of float32 (little- or big-endian, C order), for frames that
//! must not be quantised (renders, other datasets' float depth, parity tests): RGB `[H, W, 3]` in [0, 1],
//! depth `[H, W]` in metres (`depth_scale` does not apply), where 0, NaN and ±∞ are "no reading" (ROS's
//! REP 118 convention) and negative values are refused. [`TrajectoryWriter::lossless`] writes such frames.
//! Camera axes x right, y up, looking along -z; world y is up. Paths are relative to the folder.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::core::error::{Error, Result};
use crate::core::geometry::floor::UpEstimate;
use crate::core::geometry::pose::{pose_from_row_major, pose_to_row_major, Pose};
use crate::core::geometry::Intrinsics;

/// The format tag of `trajectory.json`.
pub(crate) const TRAJECTORY_FORMAT: &str = "lernr-trajectory/1";
/// The file name inside a trajectory folder.
pub(crate) const TRAJECTORY_FILE: &str = "trajectory.json";

#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrajectoryJson {
    format: String,
    intrinsics: Intrinsics,
    depth_scale: f64,
    /// Unit vector of world up in world coordinates; absent = +y.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    world_up: Option<[f64; 3]>,
    /// What `--up auto` found when `lernr import` estimated `world_up`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    world_up_estimate: Option<UpEstimate>,
    /// Size the RGB images are stored at when it differs from the intrinsics' (resized on load).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    rgb_size: Option<ImageSize>,
    /// Depth readings beyond this many metres are "no reading".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    max_depth_m: Option<f64>,
    frames: Vec<FrameJson>,
}

/// An image size in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageSize {
    pub width: u32,
    pub height: u32,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct FrameJson {
    rgb: String,
    depth: String,
    camera_to_world: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    instance: Option<String>,
    /// Seconds, as the recording stamped the RGB image (imported recordings).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    timestamp_s: Option<f64>,
}

/// One RGB-D observation.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    pub width: usize,
    pub height: usize,
    /// `[3, H, W]` colour in [0, 1].
    pub rgb: Vec<f32>,
    /// `[H, W]` planar depth in metres; 0 = no reading.
    pub depth_m: Vec<f32>,
}

impl RgbdFrame {
    /// Checks buffer sizes and that depth is finite and non-negative.
    pub(crate) fn validate(&self) -> Result<()> {
        let n = self.width * self.height;
        if n == 0 || self.rgb.len() != 3 * n || self.depth_m.len() != n {
            return Err(Error::Input(format!(
                "frame of {}x{} needs {} RGB and {} depth values, got {} and {}",
                self.width,
                self.height,
                3 * n,
                n,
                self.rgb.len(),
                self.depth_m.len()
            )));
        }
        if self.depth_m.iter().any(|d| !d.is_finite() || *d < 0.0) {
            return Err(Error::Input(
                "depth must be finite and >= 0 metres (0 = no reading)".into(),
            ));
        }
        Ok(())
    }
}

/// Where one frame's files are and its pose.
#[derive(Debug, Clone)]
pub struct FrameRecord {
    pub rgb_path: PathBuf,
    pub depth_path: PathBuf,
    pub camera_to_world: Pose,
    /// 16-bit instance-id PNG, for simulated trajectories.
    pub instance_path: Option<PathBuf>,
    /// Seconds, as the recording stamped the RGB image (imported recordings; `None` otherwise).
    pub timestamp_s: Option<f64>,
}

/// An opened, validated trajectory folder. Frames are loaded on demand with [`Trajectory::load_frame`].
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub root: PathBuf,
    pub intrinsics: Intrinsics,
    /// Depth PNG units per metre.
    pub depth_scale: f64,
    pub frames: Vec<FrameRecord>,
    /// Unit vector of world up in world coordinates; `None` = +y (Habitat's and lernr's own convention).
    pub world_up: Option<[f64; 3]>,
    /// What the estimate of world up found, when `lernr import --up auto` decided `world_up` (carried into
    /// the map's metadata).
    pub world_up_estimate: Option<UpEstimate>,
    /// Size the RGB images are stored at, when it differs from the intrinsics' (ScanNet's 1296 × 968 colour beside
    /// 640 × 480 depth): [`Trajectory::load_frame`] resizes them bilinearly to the intrinsics' size.
    pub rgb_size: Option<ImageSize>,
    /// Depth readings beyond this many metres load as "no reading" (0).
    pub max_depth_m: Option<f64>,
}

impl Trajectory {
    /// Opens `dir/trajectory.json` and validates it: format tag, intrinsics, depth scale, at least one
    /// frame, every pose a finite rigid transform, every referenced file present.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self> {
        let root = dir.as_ref().to_path_buf();
        let json_path = root.join(TRAJECTORY_FILE);
        let bad = |msg: String| Error::Trajectory {
            path: json_path.clone(),
            msg,
        };
        let text = std::fs::read_to_string(&json_path).map_err(|e| Error::io(&json_path, e))?;
        let parsed: TrajectoryJson =
            serde_json::from_str(&text).map_err(|e| bad(format!("invalid JSON: {e}")))?;
        if parsed.format != TRAJECTORY_FORMAT {
            return Err(bad(format!(
                "format is '{}', expected '{TRAJECTORY_FORMAT}'",
                parsed.format
            )));
        }
        parsed
            .intrinsics
            .validate()
            .map_err(|e| bad(e.to_string()))?;
        if !(parsed.depth_scale.is_finite() && parsed.depth_scale > 0.0) {
            return Err(bad(format!(
                "depth_scale must be a positive number of units per metre, got {}",
                parsed.depth_scale
            )));
        }
        if parsed.frames.is_empty() {
            return Err(bad("the trajectory has no frames".into()));
        }
        let world_up = match parsed.world_up {
            None => None,
            Some(up) => Some(unit_up(up).map_err(|msg| bad(format!("world_up: {msg}")))?),
        };
        if let Some(size) = parsed.rgb_size {
            if size.width == 0 || size.height == 0 {
                return Err(bad(format!(
                    "rgb_size must be positive, got {}x{}",
                    size.width, size.height
                )));
            }
        }
        if let Some(m) = parsed.max_depth_m {
            if !(m.is_finite() && m > 0.0) {
                return Err(bad(format!(
                    "max_depth_m must be a positive number of metres, got {m}"
                )));
            }
        }
        let mut frames = Vec::with_capacity(parsed.frames.len());
        for (index, f) in parsed.frames.iter().enumerate() {
            let camera_to_world =
                pose_from_row_major(&f.camera_to_world).map_err(|e| Error::Frame {
                    index,
                    path: json_path.clone(),
                    msg: format!("camera_to_world: {e}"),
                })?;
            let rgb_path = root.join(&f.rgb);
            let depth_path = root.join(&f.depth);
            let instance_path = f.instance.as_ref().map(|p| root.join(p));
            for p in [&rgb_path, &depth_path]
                .into_iter()
                .chain(instance_path.as_ref())
            {
                if !p.is_file() {
                    return Err(Error::Frame {
                        index,
                        path: p.clone(),
                        msg: "file is missing".into(),
                    });
                }
            }
            frames.push(FrameRecord {
                rgb_path,
                depth_path,
                camera_to_world,
                instance_path,
                timestamp_s: f.timestamp_s,
            });
        }
        Ok(Trajectory {
            root,
            intrinsics: parsed.intrinsics,
            depth_scale: parsed.depth_scale,
            frames,
            world_up,
            world_up_estimate: parsed.world_up_estimate,
            rgb_size: parsed.rgb_size,
            max_depth_m: parsed.max_depth_m,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Always false for an opened trajectory (empty ones are rejected).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Loads frame `index`: RGB to [0, 1], depth to metres. Checks both images have the intrinsics' size and
    /// that depth is a 16-bit single-channel PNG.
    pub fn load_frame(&self, index: usize) -> Result<RgbdFrame> {
        let rec = self.record(index)?;
        let (w, h) = (
            self.intrinsics.width as usize,
            self.intrinsics.height as usize,
        );
        let frame_err = |path: &Path, msg: String| Error::Frame {
            index,
            path: path.to_path_buf(),
            msg,
        };
        let (rgb_w, rgb_h) = self
            .rgb_size
            .map_or((w, h), |s| (s.width as usize, s.height as usize));
        let rgb = if is_npy(&rec.rgb_path) {
            load_rgb_npy(&rec.rgb_path, rgb_w, rgb_h)
        } else {
            load_rgb_image(&rec.rgb_path, rgb_w, rgb_h)
        }
        .map_err(|msg| frame_err(&rec.rgb_path, msg))?;
        let rgb = crate::core::image::resize_bilinear(&rgb, 3, rgb_h, rgb_w, h, w);
        let depth_m = self.load_depth(index)?;
        Ok(RgbdFrame {
            width: w,
            height: h,
            rgb,
            depth_m,
        })
    }
}

/// `up` scaled to unit length; refuses non-finite or (near) zero vectors.
pub(crate) fn unit_up(up: [f64; 3]) -> std::result::Result<[f64; 3], String> {
    let norm = up.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm.is_finite() && norm > 1e-9) {
        return Err(format!("expected a non-zero direction, got {up:?}"));
    }
    Ok(up.map(|v| v / norm))
}

impl Trajectory {
    /// Frame `index`'s record, or an error naming the trajectory's length.
    fn record(&self, index: usize) -> Result<&FrameRecord> {
        self.frames.get(index).ok_or_else(|| {
            Error::Input(format!(
                "frame {index} out of range (trajectory has {})",
                self.len()
            ))
        })
    }

    /// Frame `index`'s depth alone, `[H, W]` metres (0 = no reading, `max_depth_m` applied), without decoding
    /// its colour image: for what needs only geometry (the floor estimate of world up).
    pub fn load_depth(&self, index: usize) -> Result<Vec<f32>> {
        let rec = self.record(index)?;
        let (w, h) = (
            self.intrinsics.width as usize,
            self.intrinsics.height as usize,
        );
        let mut depth_m = if is_npy(&rec.depth_path) {
            load_depth_npy(&rec.depth_path, w, h)
        } else {
            load_depth_png(&rec.depth_path, w, h, self.depth_scale as f32)
        }
        .map_err(|msg| Error::Frame {
            index,
            path: rec.depth_path.clone(),
            msg,
        })?;
        if let Some(max) = self.max_depth_m {
            let max = max as f32;
            depth_m
                .iter_mut()
                .filter(|d| **d > max)
                .for_each(|d| *d = 0.0);
        }
        Ok(depth_m)
    }

    /// Checks frame `index`'s image files by their headers only (no pixel is decoded): RGB of the size the
    /// trajectory says (`rgb_size`, else the intrinsics') with 8-bit colour, depth of the intrinsics' size and
    /// 16-bit single-channel. `.npy` frames are checked when loaded. What `lernr import` runs on every frame.
    pub fn check_frame_headers(&self, index: usize) -> Result<()> {
        let rec = self.record(index)?;
        let (w, h) = (self.intrinsics.width, self.intrinsics.height);
        let (rgb_w, rgb_h) = self.rgb_size.map_or((w, h), |s| (s.width, s.height));
        let frame_err = |path: &Path, msg: String| Error::Frame {
            index,
            path: path.to_path_buf(),
            msg,
        };
        let header = |path: &Path| -> Result<(u32, u32, image::ColorType)> {
            use image::ImageDecoder;
            let reader = image::ImageReader::open(path)
                .and_then(|r| r.with_guessed_format())
                .map_err(|e| Error::io(path, e))?;
            let decoder = reader
                .into_decoder()
                .map_err(|e| frame_err(path, format!("cannot read the image header: {e}")))?;
            let (dw, dh) = decoder.dimensions();
            Ok((dw, dh, decoder.color_type()))
        };
        if !is_npy(&rec.rgb_path) {
            let (gw, gh, color) = header(&rec.rgb_path)?;
            if !matches!(color, image::ColorType::Rgb8 | image::ColorType::Rgba8) {
                return Err(frame_err(
                    &rec.rgb_path,
                    format!("expected an 8-bit RGB image, got {color:?}"),
                ));
            }
            check_size(
                "RGB",
                (gw as usize, gh as usize),
                rgb_w as usize,
                rgb_h as usize,
            )
            .map_err(|m| frame_err(&rec.rgb_path, m))?;
        }
        if !is_npy(&rec.depth_path) {
            let (gw, gh, color) = header(&rec.depth_path)?;
            if color != image::ColorType::L16 {
                return Err(frame_err(
                    &rec.depth_path,
                    format!("depth must be a 16-bit single-channel PNG, got {color:?}"),
                ));
            }
            check_size("depth", (gw as usize, gh as usize), w as usize, h as usize)
                .map_err(|m| frame_err(&rec.depth_path, m))?;
        }
        Ok(())
    }
}

/// A picture and its depth image as one frame, outside any trajectory (`lernr locate`): RGB an 8-bit PNG or
/// JPEG, depth a 16-bit single-channel PNG in `depth_scale` units per metre (0 = no reading) or a float32
/// `[H, W]` `.npy` of metres, both of the same size.
pub fn load_rgbd_files(rgb_path: &Path, depth_path: &Path, depth_scale: f64) -> Result<RgbdFrame> {
    if !(depth_scale > 0.0 && depth_scale.is_finite()) {
        return Err(Error::Config(format!(
            "the depth scale must be > 0 units per metre, got {depth_scale}"
        )));
    }
    let image_err = |path: &Path, msg: String| Error::Image {
        path: path.to_path_buf(),
        msg,
    };
    let (w, h) = image::image_dimensions(rgb_path)
        .map_err(|e| image_err(rgb_path, format!("cannot read the picture: {e}")))?;
    let (w, h) = (w as usize, h as usize);
    let rgb = load_rgb_image(rgb_path, w, h).map_err(|m| image_err(rgb_path, m))?;
    let depth_m = if is_npy(depth_path) {
        load_depth_npy(depth_path, w, h)
    } else {
        let (dw, dh) = image::image_dimensions(depth_path)
            .map_err(|e| image_err(depth_path, format!("cannot read the depth image: {e}")))?;
        if (dw as usize, dh as usize) != (w, h) {
            return Err(image_err(
                depth_path,
                format!(
                    "the depth image is {dw}x{dh} but the picture {} is {w}x{h}: they must be the same size \
                     (the depth registered to the colour camera)",
                    rgb_path.display()
                ),
            ));
        }
        load_depth_png(depth_path, w, h, depth_scale as f32)
    }
    .map_err(|m| image_err(depth_path, m))?;
    let frame = RgbdFrame {
        width: w,
        height: h,
        rgb,
        depth_m,
    };
    frame.validate()?;
    Ok(frame)
}

fn is_npy(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npy"))
}

/// An 8-bit RGB(A) PNG or JPEG of `w × h` as `[3, H, W]` in [0, 1].
fn load_rgb_image(path: &Path, w: usize, h: usize) -> std::result::Result<Vec<f32>, String> {
    let img = crate::core::image::open_image_checked(path, |gw, gh| {
        check_size("RGB", (gw as usize, gh as usize), w, h)
    })?;
    let img = match img {
        image::DynamicImage::ImageRgb8(i) => i,
        image::DynamicImage::ImageRgba8(i) => image::DynamicImage::ImageRgba8(i).to_rgb8(),
        other => {
            return Err(format!(
                "expected an 8-bit RGB image, got {:?}",
                other.color()
            ))
        }
    };
    check_size("RGB", (img.width() as usize, img.height() as usize), w, h)?;
    let n = w * h;
    let mut rgb = vec![0f32; 3 * n];
    for (i, px) in img.pixels().enumerate() {
        for c in 0..3 {
            rgb[c * n + i] = px[c] as f32 / 255.0;
        }
    }
    Ok(rgb)
}

/// A 16-bit single-channel depth PNG of `w × h` in `depth_scale` units per metre, as metres.
fn load_depth_png(
    path: &Path,
    w: usize,
    h: usize,
    depth_scale: f32,
) -> std::result::Result<Vec<f32>, String> {
    let img = crate::core::image::open_image_checked(path, |gw, gh| {
        check_size("depth", (gw as usize, gh as usize), w, h)
    })?;
    let img = match img {
        image::DynamicImage::ImageLuma16(i) => i,
        other => {
            return Err(format!(
                "depth must be a 16-bit single-channel PNG, got {:?}",
                other.color()
            ))
        }
    };
    check_size("depth", (img.width() as usize, img.height() as usize), w, h)?;
    Ok(img.pixels().map(|p| p[0] as f32 / depth_scale).collect())
}

/// A float32 `[H, W, 3]` `.npy` as `[3, H, W]`; every value must be in [0, 1] (not 0–255).
fn load_rgb_npy(path: &Path, w: usize, h: usize) -> std::result::Result<Vec<f32>, String> {
    let hwc = read_npy_f32(path, "RGB", &[h, w, 3])?;
    if let Some(i) = hwc.iter().position(|v| !(0.0..=1.0).contains(v)) {
        return Err(format!(
            "RGB value {} at row {}, column {}, channel {} is outside [0, 1] (float RGB is in [0, 1], not 0-255)",
            hwc[i],
            i / 3 / w,
            i / 3 % w,
            i % 3
        ));
    }
    let n = w * h;
    Ok((0..3 * n).map(|k| hwc[(k % n) * 3 + k / n]).collect())
}

/// A float32 `[H, W]` `.npy` of metres; 0, NaN and ±∞ become 0 (no reading), negative values are refused.
fn load_depth_npy(path: &Path, w: usize, h: usize) -> std::result::Result<Vec<f32>, String> {
    let mut depth = read_npy_f32(path, "depth", &[h, w])?;
    for (i, d) in depth.iter_mut().enumerate() {
        if !d.is_finite() {
            *d = 0.0;
        } else if *d < 0.0 {
            return Err(format!(
                "depth at row {}, column {} is {d} m; depth must be >= 0 (0, NaN or inf = no reading)",
                i / w,
                i % w
            ));
        }
    }
    Ok(depth)
}

fn check_size(
    what: &str,
    (got_w, got_h): (usize, usize),
    w: usize,
    h: usize,
) -> std::result::Result<(), String> {
    if (got_w, got_h) != (w, h) {
        return Err(format!(
            "{what} is {got_w}x{got_h}, the intrinsics say {w}x{h}"
        ));
    }
    Ok(())
}

/// Reads a float32 `.npy` array of exactly `shape` (C order). The header is checked before the data is read, so
/// a file claiming a huge array is refused without allocating it.
fn read_npy_f32(path: &Path, what: &str, shape: &[usize]) -> std::result::Result<Vec<f32>, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("cannot open: {e}"))?;
    let file_len = file
        .metadata()
        .map_err(|e| format!("cannot open: {e}"))?
        .len();
    let npy = npyz::NpyFile::new(std::io::BufReader::new(file))
        .map_err(|e| format!("not a NumPy .npy file: {e}"))?;
    let got: Vec<u64> = npy.shape().to_vec();
    if got.len() != shape.len() || got.iter().zip(shape).any(|(&g, &s)| g != s as u64) {
        return Err(format!(
            "{what} array has shape {got:?}, expected {shape:?} (height, width{})",
            if shape.len() == 3 { ", 3" } else { "" }
        ));
    }
    if npy.order() != npyz::Order::C {
        return Err(format!(
            "{what} array is in Fortran order; save it in C order (numpy's default)"
        ));
    }
    let dtype = npy.dtype();
    let is_f32 = matches!(&dtype, npyz::DType::Plain(t) if t.type_char() == npyz::TypeChar::Float && t.size_field() == 4);
    if !is_f32 {
        return Err(format!(
            "{what} array has dtype {}, expected float32",
            dtype.descr()
        ));
    }
    // The shape equals the caller's (a checked image size), so this cannot overflow; a file too short for it is
    // refused up front with a clear message instead of failing part-way through the read.
    let need = shape.iter().product::<usize>() as u64 * 4;
    if file_len < need {
        return Err(format!(
            "{what} array claims {shape:?} float32 values ({need} bytes) but the file has {file_len} bytes (truncated?)"
        ));
    }
    npy.into_vec::<f32>()
        .map_err(|e| format!("cannot read the {what} array: {e}"))
}

/// Writes `data` as a little-endian float32 `.npy` of `shape` (C order).
fn write_npy_f32(path: &Path, data: &[f32], shape: &[usize]) -> Result<()> {
    use npyz::WriterBuilder;
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let shape: Vec<u64> = shape.iter().map(|&s| s as u64).collect();
    let write = || -> std::io::Result<()> {
        let mut writer = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&shape)
            .writer(std::io::BufWriter::new(file))
            .begin_nd()?;
        writer.extend(data.iter().copied())?;
        writer.finish()
    };
    write().map_err(|e| Error::io(path, e))
}

/// Loads a 16-bit instance-id PNG as row-major ids.
pub fn load_instance_png(path: &Path) -> Result<(usize, usize, Vec<u16>)> {
    let img = crate::core::image::open_image(path).map_err(|msg| Error::Image {
        path: path.into(),
        msg,
    })?;
    let img = img.into_luma16();
    let (w, h) = img.dimensions();
    Ok((w as usize, h as usize, img.into_raw()))
}

/// How [`TrajectoryWriter`] stores a frame's images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) enum FrameEncoding {
    /// 8-bit RGB PNG, 16-bit depth PNG in `depth_scale` units (what cameras record; quantised).
    #[default]
    Png,
    /// float32 `.npy`: RGB `[H, W, 3]`, depth `[H, W]` in metres (exact).
    Float32Npy,
}

/// Writes a `lernr-trajectory/1` folder frame by frame; `finish` writes `trajectory.json` atomically.
pub struct TrajectoryWriter {
    root: PathBuf,
    intrinsics: Intrinsics,
    depth_scale: f64,
    encoding: FrameEncoding,
    frames: Vec<FrameJson>,
    world_up: Option<[f64; 3]>,
    world_up_estimate: Option<UpEstimate>,
    rgb_size: Option<ImageSize>,
    max_depth_m: Option<f64>,
}

impl TrajectoryWriter {
    /// Creates `dir/rgb` and `dir/depth`.
    pub fn create(dir: impl AsRef<Path>, intrinsics: Intrinsics, depth_scale: f64) -> Result<Self> {
        intrinsics.validate()?;
        if !(depth_scale.is_finite() && depth_scale > 0.0) {
            return Err(Error::Config(format!(
                "depth_scale must be > 0, got {depth_scale}"
            )));
        }
        let root = dir.as_ref().to_path_buf();
        for sub in ["rgb", "depth"] {
            let p = root.join(sub);
            std::fs::create_dir_all(&p).map_err(|e| Error::io(&p, e))?;
        }
        Ok(TrajectoryWriter {
            root,
            intrinsics,
            depth_scale,
            encoding: FrameEncoding::Png,
            frames: Vec::new(),
            world_up: None,
            world_up_estimate: None,
            rgb_size: None,
            max_depth_m: None,
        })
    }

    /// Records world up (a direction in world coordinates, scaled to unit length); without it readers take +y.
    pub fn with_world_up(mut self, up: [f64; 3]) -> Result<Self> {
        self.world_up = Some(unit_up(up).map_err(|m| Error::Config(format!("world up: {m}")))?);
        Ok(self)
    }

    /// Records what the estimate of world up found (beside [`TrajectoryWriter::with_world_up`]).
    pub fn with_world_up_estimate(mut self, estimate: Option<UpEstimate>) -> Self {
        self.world_up_estimate = estimate;
        self
    }

    /// Records that the RGB files are stored at `size` (resized to the intrinsics' size on load); for
    /// [`TrajectoryWriter::copy_frame`] of recordings whose colour and depth differ in size.
    pub fn with_rgb_size(mut self, size: ImageSize) -> Self {
        self.rgb_size = (size.width != self.intrinsics.width
            || size.height != self.intrinsics.height)
            .then_some(size);
        self
    }

    /// Records that depth beyond `max_depth_m` metres is "no reading" (applied on load).
    pub fn with_max_depth(mut self, max_depth_m: Option<f64>) -> Result<Self> {
        if let Some(m) = max_depth_m {
            if !(m.is_finite() && m > 0.0) {
                return Err(Error::Config(format!(
                    "the maximum depth must be > 0 m, got {m}"
                )));
            }
        }
        self.max_depth_m = max_depth_m;
        Ok(self)
    }

    /// Copies one frame's image files byte for byte (no decoding: as fast as the disk) as
    /// `rgb/NNNNNN.<ext>` and `depth/NNNNNN.<ext>`, and records its pose and timestamp. The caller checks the
    /// files (sizes, bit depth) beforehand; returns the bytes copied.
    pub fn copy_frame(
        &mut self,
        rgb_src: &Path,
        depth_src: &Path,
        camera_to_world: &Pose,
        timestamp_s: Option<f64>,
    ) -> Result<u64> {
        crate::core::geometry::pose::validate_rigid(camera_to_world)?;
        let i = self.frames.len();
        let ext = |p: &Path| {
            p.extension()
                .and_then(|e| e.to_str())
                .map(|e| e.to_ascii_lowercase())
                .unwrap_or_else(|| "png".into())
        };
        let rgb = format!("rgb/{i:06}.{}", ext(rgb_src));
        let depth = format!("depth/{i:06}.{}", ext(depth_src));
        let mut bytes = 0;
        for (src, rel) in [(rgb_src, &rgb), (depth_src, &depth)] {
            bytes += std::fs::copy(src, self.root.join(rel)).map_err(|e| Error::io(src, e))?;
        }
        self.frames.push(FrameJson {
            rgb,
            depth,
            camera_to_world: pose_to_row_major(camera_to_world).to_vec(),
            instance: None,
            timestamp_s,
        });
        Ok(bytes)
    }

    /// Frames written so far.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True before the first frame.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Stores the frames that follow as float32 `.npy` files instead of PNGs, so they load back bit for bit.
    pub fn lossless(mut self) -> Self {
        self.encoding = FrameEncoding::Float32Npy;
        self
    }

    /// Writes one frame's images (by default PNGs: RGB 8-bit, depth 16-bit in `depth_scale` units; see
    /// [`TrajectoryWriter::lossless`]) and records its pose.
    pub fn push(&mut self, frame: &RgbdFrame, camera_to_world: &Pose) -> Result<()> {
        self.push_with_instance(frame, camera_to_world, None)
    }

    /// [`TrajectoryWriter::push`] plus a row-major instance-id image (written as `instance/NNNNNN.png`).
    pub(crate) fn push_with_instance(
        &mut self,
        frame: &RgbdFrame,
        camera_to_world: &Pose,
        instance: Option<&[u16]>,
    ) -> Result<()> {
        frame.validate()?;
        crate::core::geometry::pose::validate_rigid(camera_to_world)?;
        if (frame.width, frame.height)
            != (
                self.intrinsics.width as usize,
                self.intrinsics.height as usize,
            )
        {
            return Err(Error::Input(format!(
                "frame is {}x{}, the trajectory's intrinsics are {}x{}",
                frame.width, frame.height, self.intrinsics.width, self.intrinsics.height
            )));
        }
        let i = self.frames.len();
        let (h, w) = (frame.height, frame.width);
        let (rgb, depth) = match self.encoding {
            FrameEncoding::Png => {
                let (rgb, depth) = (format!("rgb/{i:06}.png"), format!("depth/{i:06}.png"));
                crate::core::image::save_rgb_png(&self.root.join(&rgb), &frame.rgb, h, w)?;
                crate::core::image::save_depth_png(
                    &self.root.join(&depth),
                    &frame.depth_m,
                    h,
                    w,
                    self.depth_scale,
                )?;
                (rgb, depth)
            }
            FrameEncoding::Float32Npy => {
                let (rgb, depth) = (format!("rgb/{i:06}.npy"), format!("depth/{i:06}.npy"));
                let n = h * w;
                let hwc: Vec<f32> = (0..3 * n).map(|k| frame.rgb[(k % 3) * n + k / 3]).collect();
                write_npy_f32(&self.root.join(&rgb), &hwc, &[h, w, 3])?;
                write_npy_f32(&self.root.join(&depth), &frame.depth_m, &[h, w])?;
                (rgb, depth)
            }
        };
        let instance = match instance {
            None => None,
            Some(ids) => {
                if ids.len() != frame.width * frame.height {
                    return Err(Error::Input(format!(
                        "instance image has {} ids, the frame {} pixels",
                        ids.len(),
                        frame.width * frame.height
                    )));
                }
                let dir = self.root.join("instance");
                std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
                let name = format!("instance/{i:06}.png");
                let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
                    frame.width as u32,
                    frame.height as u32,
                    ids.to_vec(),
                )
                .expect("size checked above");
                let path = self.root.join(&name);
                img.save(&path).map_err(|e| Error::Frame {
                    index: i,
                    path: path.clone(),
                    msg: format!("cannot write instance PNG: {e}"),
                })?;
                Some(name)
            }
        };
        self.frames.push(FrameJson {
            rgb,
            depth,
            camera_to_world: pose_to_row_major(camera_to_world).to_vec(),
            instance,
            timestamp_s: None,
        });
        Ok(())
    }

    /// Writes `trajectory.json`; returns its path.
    pub fn finish(self) -> Result<PathBuf> {
        let json = TrajectoryJson {
            format: TRAJECTORY_FORMAT.into(),
            intrinsics: self.intrinsics,
            depth_scale: self.depth_scale,
            world_up: self.world_up,
            world_up_estimate: self.world_up_estimate,
            rgb_size: self.rgb_size,
            max_depth_m: self.max_depth_m,
            frames: self.frames,
        };
        let path = self.root.join(TRAJECTORY_FILE);
        let text = serde_json::to_string_pretty(&json).map_err(|e| Error::Trajectory {
            path: path.clone(),
            msg: e.to_string(),
        })?;
        crate::core::fsutil::write_atomic(&path, text.as_bytes())?;
        Ok(path)
    }
}
