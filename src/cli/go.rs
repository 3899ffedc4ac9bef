//! `lernr go`: show the way to something on the map.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};

use super::common::*;
use lernr::core::geometry::pose::PoseArg;
use lernr::map::{load_map, LatentMap};
use lernr::models::RnrModel;
use lernr::query::{QueryConfig, Searcher};
use lernr::vl::VisionLanguage;

#[derive(clap::Args)]
pub(super) struct GoArgs {
    map: PathBuf,
    /// What to go to; commas separate items visited one after another.
    query: String,
    /// Start pose 'x,z,yaw_deg' in the map frame (or 16 numbers, world frame); default: the last frame.
    #[arg(long, allow_hyphen_values = true)]
    from: Option<String>,
    /// One preview per candidate, for ambiguous queries (single item only).
    #[arg(long, default_value_t = 1)]
    candidates: usize,
    #[command(flatten)]
    clip: ClipArgs,
    /// Negative prompts (goal scores and saliency), comma-separated; `auto`: the model's own.
    #[arg(long, default_value = AUTO_NEGATIVES)]
    negatives: String,
    /// RNR-Map weights; default: those recorded in the map, then the default search.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Rays per side of each render.
    #[arg(long, default_value_t = 64)]
    res: usize,
    #[command(flatten)]
    orientation: OrientationArgs,
    /// Output folder: path.gif, topdown.png, saliency.png, summary.json, frames/.
    #[arg(short, long)]
    output: PathBuf,
}

pub(super) fn run(args: GoArgs) -> Result<()> {
    let GoArgs {
        map,
        query,
        from,
        candidates,
        clip,
        negatives,
        weights,
        res,
        orientation,
        output,
    } = args;
    run_go(
        &map,
        &query,
        from.as_deref(),
        candidates,
        &clip,
        &negatives,
        weights,
        &lernr::tasks::go::GoConfig {
            render_res: res,
            ..orientation.go_config()
        },
        &output,
    )
}

#[allow(clippy::too_many_arguments)]
fn run_go(
    map_path: &Path,
    query: &str,
    from: Option<&str>,
    candidates: usize,
    clip: &ClipArgs,
    negatives: &str,
    weights: Option<PathBuf>,
    go_cfg: &lernr::tasks::go::GoConfig,
    output: &Path,
) -> Result<()> {
    let started = Instant::now();
    let map = load_map(map_path)?;
    let vl = vl_for_map(&map, clip)?;
    go_on_map(
        started,
        map_path,
        &map,
        vl.as_ref(),
        query,
        from,
        candidates,
        negatives,
        weights,
        go_cfg,
        output,
    )
}

/// `lernr go` on a loaded map and model (`ask --preview` reuses those it searched with); `started` times the
/// whole command.
#[allow(clippy::too_many_arguments)]
pub(super) fn go_on_map(
    started: Instant,
    map_path: &Path,
    map: &LatentMap,
    vl: &dyn VisionLanguage,
    query: &str,
    from: Option<&str>,
    candidates: usize,
    negatives: &str,
    weights: Option<PathBuf>,
    go_cfg: &lernr::tasks::go::GoConfig,
    output: &Path,
) -> Result<()> {
    use lernr::planning::{occupancy_picture, Occupancy};
    use lernr::tasks::go::*;
    let model = RnrModel::load(&weights_for_map(map, weights)?)?;
    let items = lernr::query::split_list(query);
    if items.is_empty() {
        bail!("the query is empty");
    }
    if items.len() > 1 && candidates > 1 {
        bail!(
            "--candidates applies to a single item; \"{query}\" has {}",
            items.len()
        );
    }
    let cfg = QueryConfig {
        negatives: resolve_negatives(&lernr::query::split_list(negatives), vl),
        mode: vl.default_text_score(),
        threshold: lernr::query::default_threshold(vl.default_text_score()),
        max_candidates: candidates.max(1),
        ..QueryConfig::default()
    };
    let searcher = Searcher::new(vl, cfg.clone())?;
    let negative_refs: Vec<&str> = cfg.negatives.iter().map(String::as_str).collect();
    let negative_embeddings = vl.embed_texts(&negative_refs)?;
    let start = match from {
        Some(text) => {
            let p = PoseArg::parse(text)?.camera_to_map(&map.map_to_world);
            (p[(0, 3)], p[(2, 3)])
        }
        None => map
            .frame_poses
            .last()
            .map(|p| (p[(0, 3)], p[(2, 3)]))
            .context("the map has no frames")?,
    };
    let occupancy = Occupancy::from_map(map, go_cfg.occupancy);
    std::fs::create_dir_all(output)
        .with_context(|| format!("cannot create {}", output.display()))?;
    // Legs: one per candidate (single item) or one per item, chained.
    let mut legs = Vec::new();
    let mut from_m = start;
    for item in &items {
        let result = searcher.search_text(map, item, from_m)?;
        if result.candidates.is_empty() {
            bail!("nothing on the map matches \"{item}\" (no observed cell)");
        }
        let embedding = vl.embed_texts(&[item.as_str()])?.remove(0);
        let targets: Vec<_> = if items.len() == 1 {
            result.candidates.clone()
        } else {
            result.candidates[..1].to_vec()
        };
        for (k, goal) in targets.iter().enumerate() {
            let leg = go_to(
                &model,
                map,
                &occupancy,
                vl,
                item,
                &embedding,
                &negative_embeddings,
                &result.scores,
                from_m,
                goal.cell,
                go_cfg,
            )
            .with_context(|| format!("planning to \"{item}\" candidate {}", k + 1))?;
            if items.len() > 1 {
                from_m = *leg.path.points_m.last().unwrap_or(&from_m);
            }
            legs.push((goal.clone(), leg));
        }
    }
    // Pictures: top-down with every path, per leg a GIF, frames and saliency.
    let marks: Vec<_> = legs
        .iter()
        .map(|(_, leg)| (&leg.path, Some(&leg.object)))
        .collect();
    let topdown = occupancy_picture(&occupancy, &marks, None, 6);
    let save = |img: &image::RgbImage, path: &Path| -> Result<()> {
        img.save(path)
            .with_context(|| format!("cannot write {}", path.display()))
    };
    save(&topdown, &output.join("topdown.png"))?;
    let mut summary_legs = Vec::new();
    let mut chained_frames = Vec::new();
    for (i, (goal, leg)) in legs.iter().enumerate() {
        let dir = if legs.len() == 1 {
            output.to_path_buf()
        } else if items.len() == 1 {
            output.join(format!("candidate-{}", i + 1))
        } else {
            output.join(format!("leg-{}", i + 1))
        };
        std::fs::create_dir_all(dir.join("frames"))
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let mut frames = Vec::new();
        for (k, view) in leg.views.iter().enumerate() {
            let p = leg.poses_map[k];
            let robot = map.grid.cell_of(p[3] as f32, p[11] as f32);
            let td = occupancy_picture(&occupancy, &[(&leg.path, Some(&leg.object))], robot, 6);
            let img = lernr::core::image::rgb_to_image(view, leg.view_res, leg.view_res);
            save(&img, &dir.join(format!("frames/{k:03}.png")))?;
            let caption = if k + 1 == leg.views.len() {
                format!("{}: facing it", leg.query)
            } else {
                format!(
                    "{}: {:.1} of {:.1} m",
                    leg.query,
                    (k as f64 * go_cfg.step_m).min(leg.path.length_m),
                    leg.path.length_m
                )
            };
            frames.push(preview_frame(&img, &td, &caption));
        }
        write_gif(&frames, &dir.join("path.gif"), 250)?;
        chained_frames.extend(frames);
        let (gh, gw) = leg.saliency_grid;
        save(
            &saliency_picture(&leg.final_view, leg.view_res, &leg.saliency, gh, gw, 256),
            &dir.join("saliency.png"),
        )?;
        summary_legs.push(serde_json::json!({
            "query": leg.query,
            "goal": goal,
            "path_length_m": leg.path.length_m,
            "path_end_to_goal_m": leg.path.end_to_goal_m,
            "views": leg.views.len(),
            "heading_yaw_deg": leg.heading.yaw_rad.to_degrees(),
            "heading_score": leg.heading.score,
            "heading_pitch_deg": leg.heading.pitch_rad.to_degrees(),
            "headings_tried": leg.heading.tried.len(),
            "planned_view_coverage": leg.path.end_view.coverage,
            "timings_s": leg.timings,
            "folder": dir,
            "leg": leg,
        }));
        println!(
            "{}: goal cell {:?} (score {:.3}), path {:.1} m ({} views), ends {:.2} m from the goal, facing {:.0}° pitched {:.0}° at the object ({} map cells, aim {:.2} m above the floor; the map expects the planned view to have it in {:.0} % of its centre; score {:.3}); {}",
            leg.query,
            goal.cell,
            goal.score,
            leg.path.length_m,
            leg.views.len(),
            leg.path.end_to_goal_m,
            leg.heading.yaw_rad.to_degrees(),
            leg.heading.pitch_rad.to_degrees(),
            leg.object.cells.len(),
            leg.object.aim_height_m,
            100.0 * leg.path.end_view.coverage,
            leg.heading.score,
            dir.join("path.gif").display()
        );
    }
    if legs.len() > 1 && items.len() > 1 {
        write_gif(&chained_frames, &output.join("path.gif"), 250)?;
        if let Some((_, last)) = legs.last() {
            let (gh, gw) = last.saliency_grid;
            save(
                &saliency_picture(&last.final_view, last.view_res, &last.saliency, gh, gw, 256),
                &output.join("saliency.png"),
            )?;
        }
    }
    let summary = serde_json::json!({
        "map": map_path,
        "query": query,
        "start_m": start,
        "legs": summary_legs,
        "seconds": started.elapsed().as_secs_f64(),
    });
    let path = output.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    println!(
        "done in {:.1} s: {}",
        started.elapsed().as_secs_f64(),
        output.display()
    );
    Ok(())
}
