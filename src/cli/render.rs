//! `lernr render`: RGB and depth of a pose from a map.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;

use super::clip::write_f32_tensors;
use lernr::core::geometry::pose::PoseArg;
use lernr::map::load_map;
use lernr::map::render::render_view;
use lernr::models::RnrModel;

#[derive(clap::Args)]
pub(super) struct RenderArgs {
    /// Map file.
    map: PathBuf,
    /// Camera pose: 'x,z,yaw_deg' in the map frame, or 16 numbers (row-major camera_to_world in the
    /// trajectory's world frame).
    #[arg(long, allow_hyphen_values = true)]
    pose: String,
    /// Output RGB PNG.
    #[arg(short, long)]
    output: PathBuf,
    /// Also write depth as a 16-bit PNG in millimetres.
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Also write depth as a colour-mapped PNG for viewing.
    #[arg(long)]
    depth_preview: Option<PathBuf>,
    /// Also write rgb, depth and opacity as safetensors.
    #[arg(long)]
    raw: Option<PathBuf>,
    /// Rays per side (64 is RNR-Map's render resolution for the large model).
    #[arg(long, default_value_t = lernr::map::render::DEFAULT_RAYS_RES)]
    res: usize,
    /// RNR-Map weights; default: those recorded in the map, then the default search.
    #[arg(long)]
    weights: Option<PathBuf>,
}

pub(super) fn run(args: RenderArgs) -> Result<()> {
    let RenderArgs {
        map,
        pose,
        output,
        depth,
        depth_preview,
        raw,
        res,
        weights,
    } = args;
    render(
        &map,
        &pose,
        &output,
        depth.as_deref(),
        depth_preview.as_deref(),
        raw.as_deref(),
        res,
        weights,
    )
}

#[allow(clippy::too_many_arguments)]
fn render(
    map_path: &Path,
    pose: &str,
    output: &Path,
    depth: Option<&Path>,
    preview: Option<&Path>,
    raw: Option<&Path>,
    res: usize,
    weights: Option<PathBuf>,
) -> Result<()> {
    let map = load_map(map_path)?;
    let weights = lernr::map::weights_for_map(&map, weights)?;
    let model = RnrModel::load(&weights)?;
    let camera_to_map = PoseArg::parse(pose)?.camera_to_map(&map.map_to_world);
    let started = Instant::now();
    let view = render_view(&model, &map, &camera_to_map, res)?;
    tracing::info!(
        "rendered {res}x{res} rays in {:.2} s",
        started.elapsed().as_secs_f64()
    );
    lernr::core::image::save_rgb_png(output, &view.rgb, view.rgb_res, view.rgb_res)?;
    println!(
        "wrote {} ({}x{} RGB)",
        output.display(),
        view.rgb_res,
        view.rgb_res
    );
    if let Some(p) = depth {
        lernr::core::image::save_depth_png(p, &view.depth_m, view.rays_res, view.rays_res, 1000.0)?;
        println!("wrote {} (16-bit depth, millimetres)", p.display());
    }
    if let Some(p) = preview {
        lernr::core::image::save_depth_preview_png(
            p,
            &view.depth_m,
            view.rays_res,
            view.rays_res,
            model.config.far_m as f32,
        )?;
        println!(
            "wrote {} (depth preview, 0-{} m)",
            p.display(),
            model.config.far_m
        );
    }
    if let Some(p) = raw {
        write_raw(p, &view, &camera_to_map)?;
    }
    Ok(())
}

fn write_raw(
    path: &Path,
    view: &lernr::map::render::RenderedView,
    camera_to_map: &lernr::core::geometry::Pose,
) -> Result<()> {
    let pose: Vec<f32> = lernr::core::geometry::pose::pose_to_row_major(camera_to_map)
        .iter()
        .map(|v| *v as f32)
        .collect();
    let (r, q) = (view.rgb_res, view.rays_res);
    write_f32_tensors(
        path,
        &[
            ("rgb", vec![3, r, r], view.rgb.clone()),
            ("depth", vec![q, q], view.depth_m.clone()),
            ("opacity", vec![q, q], view.opacity.clone()),
            ("camera_to_map", vec![4, 4], pose),
        ],
    )
}
