//! `lernr info` (describe a map file) and `lernr convert` (a PyTorch checkpoint to safetensors).

use std::path::{Path, PathBuf};

use anyhow::Result;

use lernr::core::geometry::pose::yaw_of;
use lernr::core::geometry::GridSpec;
use lernr::map::{load_map, FusionMode, LatentMap, VlMode};

#[derive(clap::Args)]
pub(super) struct InfoArgs {
    map: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

pub(super) fn run(args: InfoArgs) -> Result<()> {
    let InfoArgs { map, json } = args;
    info(&map, json)
}

#[derive(clap::Args)]
pub(super) struct ConvertArgs {
    checkpoint: PathBuf,
    #[arg(short, long)]
    output: PathBuf,
}

pub(super) fn run_convert(args: ConvertArgs) -> Result<()> {
    let ConvertArgs { checkpoint, output } = args;
    let n = lernr::models::rnr::checkpoint::convert_to_safetensors(&checkpoint, &output)?;
    println!("wrote {n} tensors to {}", output.display());
    Ok(())
}

fn info(path: &Path, json: bool) -> Result<()> {
    let map = load_map(path)?;
    let summary = MapSummary::of(&map);
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    println!("{}: {}", path.display(), lernr::map::MAP_FORMAT);
    println!(
        "  grid         {} x {} cells of {} m ({} m across)",
        map.grid.size_cells,
        map.grid.size_cells,
        map.grid.cell_size_m,
        2.0 * map.grid.half_extent_m()
    );
    println!("  frames       {}", map.frame_poses.len());
    println!(
        "  observed     {} cells ({:.1} m²)",
        summary.observed_cells, summary.observed_area_m2
    );
    if let Some([xmin, xmax, zmin, zmax]) = summary.observed_extent_m {
        println!(
            "  extent       x {xmin:.2} .. {xmax:.2} m, z {zmin:.2} .. {zmax:.2} m (map frame)"
        );
    }
    println!("  fusion       {:?}", map.fusion);
    println!(
        "  world up     {}{}",
        lernr::core::up::up_name(&map.world_up.up),
        match &map.world_up.estimate {
            Some(e) => format!(
                " (estimated from the floor: {} of {} points, RMS {:.1} mm, first camera {:.2} m above it)",
                e.inliers,
                e.points,
                1000.0 * e.residual_m,
                e.first_camera_height_m
            ),
            None => String::new(),
        }
    );
    println!("  framing      {:?}", map.encoder_framing);
    match &map.rnr_weights {
        Some(w) => println!(
            "  rnr weights  {} ({:?}, sha256 {})",
            w.path.display(),
            w.variant,
            w.sha256
        ),
        None => println!("  rnr weights  unknown"),
    }
    match &map.vl {
        Some(v) => println!(
            "  language     {:?} {}-d codes ({:?} patch weighting) from {} {}{} in {} cells",
            v.mode,
            v.dim(),
            v.weighting,
            v.identity.backend,
            v.identity.weights.display(),
            match &v.identity.bridge {
                Some(b) => format!(
                    " + ImageNet bridge (weight {}{})",
                    b.weight,
                    b.gate.map_or(String::new(), |g| format!(", gate {g}"))
                ),
                None => String::new(),
            },
            v.count.iter().filter(|&&c| c > 0).count()
        ),
        None => println!("  language     none (built with --no-vl)"),
    }
    println!(
        "  obstacles    {} cells with points between floor and robot height",
        summary.obstacle_cells
    );
    if let Some(last) = &summary.last_pose_x_z_yaw_deg {
        println!(
            "  last pose    {:.3},{:.3},{:.1}  (x,z,yaw_deg in the map frame)",
            last[0], last[1], last[2]
        );
    }
    Ok(())
}

#[derive(serde::Serialize)]
struct VlSummary {
    mode: VlMode,
    weighting: lernr::vl::PatchWeighting,
    identity: lernr::vl::VlIdentity,
    observed_cells: usize,
}

#[derive(serde::Serialize)]
struct MapSummary {
    format: &'static str,
    grid: GridSpec,
    frames: usize,
    observed_cells: usize,
    observed_area_m2: f64,
    /// [x_min, x_max, z_min, z_max] of observed cells, metres, map frame.
    observed_extent_m: Option<[f64; 4]>,
    obstacle_cells: usize,
    fusion: FusionMode,
    world_up: lernr::map::WorldUp,
    encoder_framing: lernr::map::EncoderFraming,
    rnr_weights: Option<lernr::models::WeightsInfo>,
    vl: Option<VlSummary>,
    map_to_world: [f64; 16],
    last_pose_x_z_yaw_deg: Option<[f64; 3]>,
}

impl MapSummary {
    fn of(map: &LatentMap) -> Self {
        let s = map.grid.size_cells;
        let mut extent: Option<[f64; 4]> = None;
        for (cell, &n) in map.rnr_count.iter().enumerate() {
            if n == 0 {
                continue;
            }
            let (x0, z0) = map.grid.cell_corner_m(cell / s, cell % s);
            let (x1, z1) = (x0 + map.grid.cell_size_m, z0 + map.grid.cell_size_m);
            extent = Some(match extent {
                None => [x0, x1, z0, z1],
                Some([a, b, c, d]) => [a.min(x0), b.max(x1), c.min(z0), d.max(z1)],
            });
        }
        let observed = map.observed_cells();
        let last = map
            .frame_poses
            .last()
            .map(|p| [p[(0, 3)], p[(2, 3)], yaw_of(p).to_degrees()]);
        MapSummary {
            format: lernr::map::MAP_FORMAT,
            grid: map.grid,
            frames: map.frame_poses.len(),
            observed_cells: observed,
            observed_area_m2: observed as f64 * map.grid.cell_size_m * map.grid.cell_size_m,
            observed_extent_m: extent,
            obstacle_cells: map
                .heights
                .obstacle_count
                .iter()
                .filter(|&&c| c > 0)
                .count(),
            fusion: map.fusion,
            world_up: map.world_up,
            encoder_framing: map.encoder_framing,
            rnr_weights: map.rnr_weights.clone(),
            vl: map.vl.as_ref().map(|v| VlSummary {
                mode: v.mode,
                weighting: v.weighting,
                identity: v.identity.clone(),
                observed_cells: v.count.iter().filter(|&&c| c > 0).count(),
            }),
            map_to_world: lernr::core::geometry::pose::pose_to_row_major(&map.map_to_world),
            last_pose_x_z_yaw_deg: last,
        }
    }
}
