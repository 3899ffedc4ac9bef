//! `lernr go`: show the way to something on the map.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};

use super::common::*;
use lernr::core::geometry::pose::PoseArg;
use lernr::map::{load_map, LatentMap};
use lernr::models::RnrModel;
use lernr::query::QueryConfig;
use lernr::tasks::go::{write_gif, GoConfig};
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
    #[arg(long, default_value_t = lernr::map::render::DEFAULT_RAYS_RES)]
    res: usize,
    #[command(flatten)]
    orientation: OrientationArgs,
    /// Output folder: path.gif, topdown.png, saliency.png, summary.json, frames/.
    #[arg(short, long)]
    output: PathBuf,
    /// Print where the time went, stage by stage (planning, path renders, orientation search, VL model).
    #[arg(long)]
    profile: bool,
}

pub(super) fn run(args: GoArgs) -> Result<()> {
    let started = Instant::now();
    let map = load_map(&args.map)?;
    let vl = vl_for_map(&map, &args.clip)?;
    let from = match &args.from {
        Some(text) => Some(PoseArg::parse(text)?.camera_to_map(&map.map_to_world)),
        None => None,
    };
    let start_m = lernr::planning::start_position_m(&map, from.as_ref())?;
    let query_cfg = QueryConfig::for_model(vl.as_ref(), negatives_arg(&args.negatives), None);
    let (done, profiled) = maybe_profile(args.profile, || {
        go_on_map(
            started,
            &args.map,
            &map,
            vl.as_ref(),
            &args.query,
            start_m,
            args.candidates,
            &query_cfg,
            args.weights,
            &GoConfig {
                render_res: args.res,
                ..args.orientation.go_config()
            },
            &args.output,
        )
    });
    done?;
    if let Some(p) = &profiled {
        let renders = p
            .get("render: march rays (radiance MLP)")
            .map_or(0, |s| s.calls);
        print_profile(profiled, renders as usize, "render");
    }
    Ok(())
}

/// `lernr go` on a loaded map and model (`ask --preview` reuses those it searched with): plans with
/// [`lernr::tasks::go::go`], writes the pictures and `summary.json` into `output` and prints each leg;
/// `started` times the whole command.
#[allow(clippy::too_many_arguments)]
pub(super) fn go_on_map(
    started: Instant,
    map_path: &Path,
    map: &LatentMap,
    vl: &dyn VisionLanguage,
    query: &str,
    start_m: (f64, f64),
    candidates: usize,
    query_cfg: &QueryConfig,
    weights: Option<PathBuf>,
    go_cfg: &GoConfig,
    output: &Path,
) -> Result<()> {
    let model = RnrModel::load(&lernr::map::weights_for_map(map, weights)?)?;
    let bar = progress(0, "planning", "renders");
    let plan = lernr::tasks::go::go(
        &model,
        map,
        vl,
        query,
        start_m,
        candidates,
        query_cfg,
        go_cfg,
        &|p| {
            bar.set_message(format!("leg {}/{}: {}", p.leg, p.legs, p.stage));
            bar.set_length(p.total as u64);
            bar.set_position(p.done as u64);
        },
    )?;
    bar.finish_and_clear();
    std::fs::create_dir_all(output)
        .with_context(|| format!("cannot create {}", output.display()))?;
    let save = |img: &image::RgbImage, path: &Path| -> Result<()> {
        img.save(path)
            .with_context(|| format!("cannot write {}", path.display()))
    };
    save(&plan.topdown(), &output.join("topdown.png"))?;
    let mut summary_legs = Vec::new();
    let mut chained_frames = Vec::new();
    for (i, (goal, leg)) in plan.legs.iter().enumerate() {
        let dir = match plan.leg_folder(i) {
            Some(name) => output.join(name),
            None => output.to_path_buf(),
        };
        std::fs::create_dir_all(dir.join("frames"))
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let (views, frames) = plan.leg_frames(map, i, go_cfg.step_m);
        for (k, img) in views.iter().enumerate() {
            save(img, &dir.join(format!("frames/{k:03}.png")))?;
        }
        write_gif(&frames, &dir.join("path.gif"), 250)?;
        chained_frames.extend(frames);
        save(
            &plan.leg_saliency_picture(i, 256),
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
    if plan.legs.len() > 1 && plan.items.len() > 1 {
        write_gif(&chained_frames, &output.join("path.gif"), 250)?;
        save(
            &plan.leg_saliency_picture(plan.legs.len() - 1, 256),
            &output.join("saliency.png"),
        )?;
    }
    let summary = serde_json::json!({
        "map": map_path,
        "query": query,
        "start_m": plan.start_m,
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
