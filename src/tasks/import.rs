//! `lernr import` as a pipeline: a recording in another dataset's layout (TUM RGB-D, Replica, ScanNet) into a
//! `lernr-trajectory/1` folder, streaming: each frame's header is checked and its files copied byte for byte
//! (no pixel is decoded, so the import runs as fast as the disk), and the folder appears only when every
//! frame is in: a failed import leaves nothing behind.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::core::datasets::{read_recording, DatasetFormat, ReadOptions, ReadReport};
use crate::core::error::{Error, Result};
use crate::core::trajectory::TrajectoryWriter;
use crate::core::up::{resolve_up, UpChoice, UpEstimate};

/// The report written beside `trajectory.json`.
pub const IMPORT_REPORT_FILE: &str = "import.json";

/// What an import did.
#[derive(Debug, Clone, Serialize)]
pub struct ImportSummary {
    /// The source recording and the trajectory folder written.
    pub source: PathBuf,
    pub output: PathBuf,
    /// What the reader read and skipped, and why.
    pub read: ReadReport,
    /// World up written into the trajectory (a unit vector in the recording's world), and the estimate when
    /// it was `auto`.
    pub world_up: [f64; 3],
    pub up_estimate: Option<UpEstimate>,
    /// Image bytes copied and the time it took, seconds.
    pub bytes: u64,
    pub seconds: f64,
}

impl ImportSummary {
    /// Copy rate, MB/s (10⁶ bytes).
    pub fn megabytes_per_second(&self) -> f64 {
        self.bytes as f64 / 1e6 / self.seconds.max(1e-9)
    }
}

/// Reads `source` as `format` and writes it as a trajectory folder `output` (which must not exist yet), world
/// up as `up` says (`auto`: estimated from the floor in the first frames' depth); `progress(done, total)`
/// after each frame. Nothing is left at `output` when it fails.
pub fn import_recording(
    format: DatasetFormat,
    source: &Path,
    output: &Path,
    opts: &ReadOptions,
    up: UpChoice,
    progress: &dyn Fn(usize, usize),
) -> Result<ImportSummary> {
    if output.exists() {
        return Err(Error::Config(format!(
            "{} exists: import writes a new trajectory folder (remove it or choose another)",
            output.display()
        )));
    }
    let started = Instant::now();
    let (trajectory, read) = read_recording(format, source, opts)?;
    let (world_up, up_estimate) = resolve_up(Some(up), &trajectory)?;
    let (partial, cleanup) = partial_dir(output)?;
    let result = (|| -> Result<u64> {
        let mut writer =
            TrajectoryWriter::create(&partial, trajectory.intrinsics, trajectory.depth_scale)?
                .with_world_up(world_up)?
                .with_world_up_estimate(up_estimate)
                .with_max_depth(trajectory.max_depth_m)?;
        if let Some(size) = trajectory.rgb_size {
            writer = writer.with_rgb_size(size);
        }
        let mut bytes = 0;
        for (i, frame) in trajectory.frames.iter().enumerate() {
            trajectory.check_frame_headers(i)?;
            bytes += writer.copy_frame(
                &frame.rgb_path,
                &frame.depth_path,
                &frame.camera_to_world,
                frame.timestamp_s,
            )?;
            progress(i + 1, trajectory.len());
        }
        writer.finish()?;
        Ok(bytes)
    })();
    let bytes = match result {
        Ok(bytes) => bytes,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&cleanup);
            return Err(e);
        }
    };
    let summary = ImportSummary {
        source: source.to_path_buf(),
        output: output.to_path_buf(),
        read,
        world_up,
        up_estimate,
        bytes,
        seconds: started.elapsed().as_secs_f64(),
    };
    let report = partial.join(IMPORT_REPORT_FILE);
    let written = serde_json::to_string_pretty(&summary)
        .map_err(|e| Error::Serialization(format!("the import report: {e}")))
        .and_then(|text| crate::core::fsutil::write_atomic(&report, text.as_bytes()))
        .and_then(|_| std::fs::rename(&partial, output).map_err(|e| Error::io(output, e)));
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(&cleanup);
        return Err(e);
    }
    Ok(summary)
}

/// A fresh hidden folder beside `output` to write into before the final rename, created here (never one that
/// existed before), and the folder to remove when the import fails: the partial folder, or the first of
/// `output`'s parent folders that did not exist.
fn partial_dir(output: &Path) -> Result<(PathBuf, PathBuf)> {
    let name = output
        .file_name()
        .ok_or_else(|| Error::Config(format!("{} is not a folder path", output.display())))?;
    let parent = crate::core::fsutil::parent_dir(output);
    let first_missing = parent
        .ancestors()
        .take_while(|p| !p.as_os_str().is_empty() && !p.exists())
        .last()
        .map(Path::to_path_buf);
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    for attempt in 0..100 {
        let partial = parent.join(format!(
            ".{}.partial-{}-{stamp}-{attempt}",
            name.to_string_lossy(),
            std::process::id()
        ));
        match std::fs::create_dir(&partial) {
            Ok(()) => {
                let cleanup = first_missing.unwrap_or_else(|| partial.clone());
                return Ok((partial, cleanup));
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(Error::io(&partial, e)),
        }
    }
    Err(Error::Config(format!(
        "cannot create a fresh folder beside {} to import into",
        output.display()
    )))
}
