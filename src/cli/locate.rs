//! `lernr locate`: where was this picture taken?

use std::path::PathBuf;

use anyhow::{Context, Result};

use super::common::*;
use lernr::map::load_map;
use lernr::models::RnrModel;
use lernr::query::locate::location_picture;
use lernr::tasks::locate::{locate_picture, LocateAnswer, LocateRequest};

#[derive(clap::Args)]
pub(super) struct LocateArgs {
    map: PathBuf,
    /// The picture (8-bit PNG or JPEG).
    picture: PathBuf,
    /// Its depth image, registered to the picture and of its size: 16-bit PNG (see --depth-scale) or a
    /// float32 .npy of metres. Without it lernr falls back to the vision-language picture query (no pose).
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Depth PNG units per metre (1000: millimetres; TUM RGB-D: 5000).
    #[arg(long, default_value_t = lernr::tasks::locate::DEFAULT_QUERY_DEPTH_SCALE)]
    depth_scale: f64,
    /// The picture's camera `fx,fy,cx,cy` in pixels (default: 90° horizontal field of view, centred).
    #[arg(long, value_parser = parse_intrinsics)]
    intrinsics: Option<[f64; 4]>,
    /// Distinct candidates reported (at least 1 m apart), best first.
    #[arg(long, default_value_t = lernr::query::locate::DEFAULT_LOCATE_CANDIDATES)]
    candidates: usize,
    #[command(flatten)]
    search: LocateSearchArgs,
    /// RNR-Map weights; default: those recorded in the map, then the default search.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// The vision-language model of the fallback without depth (default: the map's).
    #[command(flatten)]
    clip: ClipArgs,
    /// Output folder: location.png (scores, candidates and headings over the map) and location.json.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub(super) fn run(args: LocateArgs) -> Result<()> {
    let map_path = &args.map;
    let map = load_map(map_path)?;
    let request = LocateRequest {
        picture: args.picture.clone(),
        depth: args.depth.clone(),
        depth_scale: args.depth_scale,
        intrinsics: args.intrinsics,
        config: args.search.config_with(args.candidates.max(1)),
    };
    if let Some(out) = &args.output {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    }
    let model = RnrModel::load(&lernr::map::weights_for_map(&map, args.weights.clone())?)?;
    // The vision-language model only for the fallback, and only when the map has its channels.
    let vl = if args.depth.is_none() && map.vl.is_some() {
        Some(vl_for_map(&map, &args.clip)?)
    } else {
        None
    };
    let net = if args.depth.is_some() {
        args.search.learned()?
    } else {
        None
    };
    let answer = locate_picture(&model, &map, vl.as_deref(), net.as_ref(), &request)?;
    if let Some(out) = &args.output {
        let img = match &answer {
            LocateAnswer::Pose {
                location, query, ..
            } => location_picture(
                &map,
                location,
                Some(query),
                None,
                &format!(
                    "{} (score {:.2})",
                    file_name(&args.picture),
                    location.confidence
                ),
            ),
            LocateAnswer::PictureOnly { result, .. } => {
                let stars: Vec<(usize, usize)> = result.candidates.iter().map(|g| g.cell).collect();
                let observed = &map.vl.as_ref().expect("fallback needs channels").count;
                lernr::map::picture::score_heatmap(
                    &map,
                    &result.scores,
                    observed,
                    &stars,
                    &format!("{}: picture query, no depth", file_name(&args.picture)),
                )
            }
        };
        let png = out.join("location.png");
        img.save(&png)
            .with_context(|| format!("cannot write {}", png.display()))?;
        let js = out.join("location.json");
        std::fs::write(&js, serde_json::to_string_pretty(&answer)?)
            .with_context(|| format!("cannot write {}", js.display()))?;
        if !args.json {
            println!("wrote {} and {}", png.display(), js.display());
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&answer)?);
        return Ok(());
    }
    match &answer {
        LocateAnswer::Pose {
            location,
            localizer,
            intrinsics,
            intrinsics_assumed,
            ..
        } => {
            println!("localizer: {localizer}");
            if *intrinsics_assumed {
                println!(
                    "camera assumed: fx=fy={:.1} px, centred (90° horizontal field of view); give --intrinsics \
                     for another",
                    intrinsics.fx
                );
            }
            println!(
                "{}: {} query cells within {} m, confidence {:.3} (margin {:.3} over the next place)",
                file_name(&args.picture),
                location.query_cells,
                request.config.query_range_m,
                location.confidence,
                location.margin
            );
            if let Some(why) = &location.low_confidence {
                println!("LOW CONFIDENCE: {why}");
            }
            for (i, c) in location.candidates.iter().enumerate() {
                println!(
                    "  #{} x={:.2} z={:.2} m (map frame), heading {:.0}°  cell ({}, {})  score {:.3}  overlap {:.0}%",
                    i + 1,
                    c.position_m.0,
                    c.position_m.1,
                    c.heading_deg,
                    c.cell.0,
                    c.cell.1,
                    c.score,
                    100.0 * c.overlap
                );
            }
        }
        LocateAnswer::PictureOnly { reason, result } => {
            println!("{reason}");
            for (i, g) in result.candidates.iter().enumerate() {
                println!(
                    "  #{} x={:.2} z={:.2} m (map frame)  cell ({}, {})  cosine {:.3}",
                    i + 1,
                    g.position_m.0,
                    g.position_m.1,
                    g.cell.0,
                    g.cell.1,
                    g.score
                );
            }
        }
    }
    Ok(())
}

fn file_name(path: &std::path::Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into(),
    )
}
