//! lernr as a library, in memory, without the command line: a simulated robot walks through an apartment,
//! its RGB-D frames are fused into a map one by one, the map is saved and loaded back, searched for a bed in
//! words, a path is planned to it and the view at its end rendered, and that view is searched for as a
//! picture.
//!
//! ```sh
//! cargo run --release --example library_quickstart [-- RNR_WEIGHTS]
//! ```
//!
//! Needs the RNR-Map weights ([`lernr::find_weights`]: the argument, `$LERNR_RNR_WEIGHTS` or `models/rnr/`),
//! the household model (`models/household-vl`, `models/minilm`, `models/efficientnet-lite0`: the
//! `scripts/fetch-*.sh`) and the simulator's furniture (`scripts/fetch-assets.sh`). In a robot program the
//! frames come from the camera instead of [`lernr::sim`]. CI runs it (`.ci/run`).

use std::time::Instant;

use lernr::sim::catalog::{default_assets_dir, AssetLibrary};
use lernr::sim::scene::{prepare, SimConfig};
use lernr::{
    find_weights, go, load_map, render_view, save_map, start_position_m, Error, FusionMode,
    GoConfig, GridSpec, HeightConfig, MapBuilder, Pose, QueryConfig, RnrModel, Searcher, VlSource,
};

fn main() -> lernr::Result<()> {
    let t0 = Instant::now();
    // The models: RNR-Map's autoencoder and a vision-language model (lernr's household model by default;
    // `VlSource::Clip { .. }` loads real CLIP weights).
    let model = RnrModel::load(&find_weights(std::env::args_os().nth(1).map(Into::into))?)?;
    let vl = VlSource::household_default().load()?;

    // The robot's walk: 150 RGB-D frames with their camera_to_world poses.
    let library = AssetLibrary::open(default_assets_dir())?;
    let mut sim_config = SimConfig {
        seed: 3,
        ..SimConfig::default()
    };
    sim_config.walk.frames = 150;
    let sim = prepare(&library, &sim_config)?;
    let frames = sim.camera_frames();

    // Frame by frame into a map (a robot adds each frame as it arrives).
    let mut builder = MapBuilder::new(
        &model,
        sim.config.intrinsics(),
        &frames[0].1,
        GridSpec::default(),
        HeightConfig {
            camera_height_m: sim.config.walk.camera_height_m,
            ..HeightConfig::default()
        },
        FusionMode::Mean,
    )?
    .with_vision_language(vl.as_ref(), vl.default_vl_mode())?;
    for (frame, camera_to_world) in frames {
        builder.add_frame(frame, camera_to_world)?;
    }
    let map = builder.finish();
    println!(
        "map: {} frames, {} of {} cells observed ({:.1} s)",
        map.frame_poses.len(),
        map.observed_cells(),
        map.grid.num_cells(),
        t0.elapsed().as_secs_f64()
    );

    // Saved and loaded back: the same map.
    let path = std::env::temp_dir().join(format!(
        "lernr-quickstart-{}.safetensors",
        std::process::id()
    ));
    save_map(&map, &path)?;
    let loaded = load_map(&path)?;
    std::fs::remove_file(&path).map_err(|e| Error::Io {
        path: path.clone(),
        source: e,
    })?;
    assert_eq!(
        loaded.rnr, map.rnr,
        "the map file keeps the latents bit for bit"
    );
    let map = loaded;

    // A search in words, from where the robot stands.
    let start_m = start_position_m(&map, None)?;
    let query = QueryConfig::for_model(vl.as_ref(), None, None);
    let searcher = Searcher::new(vl.as_ref(), query.clone())?;
    let found = searcher.search_text(&map, "bed", start_m)?;
    let goal = found
        .goal()
        .ok_or_else(|| Error::Input("nothing on the map to search".into()))?;
    println!(
        "bed: cell {:?} at ({:.2}, {:.2}) m in the map frame, score {:.3}",
        goal.cell, goal.position_m.0, goal.position_m.1, goal.score
    );

    // A path there, and the view at its end turned towards the bed.
    let plan = go(
        &model,
        &map,
        vl.as_ref(),
        "bed",
        start_m,
        1,
        &query,
        &GoConfig {
            render_path: false,
            ..GoConfig::default()
        },
        &|_| {},
    )?;
    let leg = &plan.legs[0].1;
    println!(
        "path: {:.1} m in {} cells from ({:.2}, {:.2}) m, ends {:.2} m from the goal, facing {:.0}°",
        leg.path.length_m,
        leg.path.cells.len(),
        start_m.0,
        start_m.1,
        leg.path.end_to_goal_m,
        leg.heading.yaw_rad.to_degrees()
    );
    let last = leg.poses_map.last().expect("a leg has its final pose");
    let camera_to_map = Pose::from_row_slice(last);
    let view = render_view(&model, &map, &camera_to_map, 64)?;
    println!(
        "rendered the view at the path's end: {0}x{0} rays, mean depth {1:.2} m",
        view.rays_res,
        view.depth_m.iter().sum::<f32>() / view.depth_m.len() as f32
    );

    // That view as a picture query: where on the map does it look like this?
    let picture = lernr::core::image::rgb_to_image(&view.rgb, view.rgb_res, view.rgb_res);
    let by_picture = searcher.search_image(&map, "the view", &picture, start_m)?;
    if let Some(g) = by_picture.goal() {
        let d = (g.position_m.0 - goal.position_m.0).hypot(g.position_m.1 - goal.position_m.1);
        println!(
            "the rendered view, searched as a picture: cell {:?}, {d:.2} m from the bed's goal",
            g.cell
        );
    }
    println!("done in {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}
