//! `lernr import`: a TUM RGB-D, Replica or ScanNet recording into a lernr-trajectory/1 folder.

use std::path::PathBuf;

use anyhow::Result;

use super::common::*;
use lernr::core::datasets::DatasetFormat;
use lernr::core::up::UpChoice;
use lernr::tasks::import::{import_recording, IMPORT_REPORT_FILE};

#[derive(clap::Args)]
pub(super) struct ImportArgs {
    /// The recording's layout: tum (TUM RGB-D benchmark), replica (as NICE-SLAM distributes it), scannet (a
    /// scene exported by ScanNet's SensReader).
    format: DatasetFormat,
    /// The recording's folder.
    source: PathBuf,
    /// The trajectory folder to write (must not exist).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    recording: RecordingArgs,
    /// World up in the recording's world: auto (the floor in the first frames' depth, snapped to an axis
    /// within 2°), or +x, -x, +y, -y, +z, -z.
    #[arg(long, default_value = "auto")]
    up: UpChoice,
}

pub(super) fn run(args: ImportArgs) -> Result<()> {
    let ImportArgs {
        format,
        source,
        output,
        recording,
        up,
    } = args;
    let bar = progress(0, "importing", "frames");
    let summary = import_recording(
        format,
        &source,
        &output,
        &recording.read_options(),
        up,
        &|done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64)
        },
    )?;
    bar.finish_and_clear();
    print_read_report(&summary.read);
    print_world_up(&lernr::map::WorldUp {
        up: summary.world_up,
        estimate: summary.up_estimate,
    });
    println!(
        "wrote {} frames to {} ({:.0} MB copied in {:.2} s, {:.0} MB/s; report in {IMPORT_REPORT_FILE})",
        summary.read.read,
        output.display(),
        summary.bytes as f64 / 1e6,
        summary.seconds,
        summary.megabytes_per_second()
    );
    Ok(())
}
