//! RNR-Map on a simulated apartment: simulates a walk, builds a latent map from its RGB-D frames with the
//! pretrained autoencoder, then renders views from the map. Top row: simulator ground truth; middle: RNR-Map
//! render at the same pose; bottom: rendered depth. The first columns are poses of the walk, the last ones
//! novel poses (random navigable spots and headings the walk never took).
//!
//! `cargo run --release --example sim_reconstruction -- ASSETS WEIGHTS SEED FRAMES OUT.png`

use lernr::core::geometry::pose::yaw_pose;
use lernr::core::geometry::GridSpec;
use lernr::core::image::rgb_to_image;
use lernr::core::rng::SimRng;
use lernr::map::render::render_view;
use lernr::map::{FusionMode, HeightConfig, MapBuilder};
use lernr::models::RnrModel;
use lernr::sim::catalog::AssetLibrary;
use lernr::sim::raster::render;
use lernr::sim::scene::{prepare, to_rgbd, SimConfig};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        args.len() == 6,
        "usage: sim_reconstruction ASSETS WEIGHTS SEED FRAMES OUT.png"
    );
    let library = AssetLibrary::open(&args[1])?;
    let model = RnrModel::load(&args[2])?;
    let mut config = SimConfig {
        seed: args[3].parse()?,
        ..SimConfig::default()
    };
    config.walk.frames = args[4].parse()?;
    let sim = prepare(&library, &config)?;
    let frames: Vec<_> = (0..sim.states.len())
        .map(|i| {
            (
                to_rgbd(&sim.render_frame(i)),
                sim.states[i].camera_to_world(config.walk.camera_height_m),
            )
        })
        .collect();
    let t0 = std::time::Instant::now();
    let mut builder = MapBuilder::new(
        &model,
        config.intrinsics(),
        &frames[0].1,
        GridSpec::default(),
        HeightConfig::default(),
        FusionMode::Mean,
    )?;
    builder.add_frames(&frames)?;
    let map = builder.finish();
    eprintln!(
        "map of {} frames built in {:.1} s",
        frames.len(),
        t0.elapsed().as_secs_f64()
    );

    let walk_cols = 6;
    let mut poses: Vec<_> = (0..walk_cols)
        .map(|k| frames[k * (frames.len() - 1) / (walk_cols - 1)].1)
        .collect();
    // Novel poses: random free cells of the navigable grid, random headings.
    let mut rng = SimRng::new(config.seed, 99);
    let free: Vec<(usize, usize)> = (0..sim.grid.rows)
        .flat_map(|r| (0..sim.grid.cols).map(move |c| (r, c)))
        .filter(|&(r, c)| sim.grid.is_free(r, c))
        .collect();
    for _ in 0..4 {
        let (r, c) = *rng.pick(&free);
        let p = sim.grid.center_of(r, c);
        poses.push(yaw_pose(
            p[0],
            config.walk.camera_height_m,
            p[1],
            rng.range(-std::f64::consts::PI, std::f64::consts::PI),
        ));
    }
    let (mut top, mut mid, mut bottom) = (vec![], vec![], vec![]);
    let world_to_map = lernr::core::geometry::pose::rigid_inverse(&map.map_to_world);
    for pose in &poses {
        let truth = to_rgbd(&render(
            &sim.world,
            pose,
            &config.intrinsics(),
            config.max_depth_m,
        ));
        top.push(rgb_to_image(&truth.rgb, truth.height, truth.width));
        let view = render_view(&model, &map, &(world_to_map * pose), 64)?;
        mid.push(rgb_to_image(&view.rgb, view.rgb_res, view.rgb_res));
        bottom.push(image::RgbImage::from_fn(64, 64, |x, y| {
            let d = view.depth_m[(y * 64 + x) as usize] / model.config.far_m as f32;
            image::Rgb(lernr::core::draw::colormap(1.0 - d))
        }));
    }
    let all: Vec<_> = top.into_iter().chain(mid).chain(bottom).collect();
    lernr::core::draw::contact_sheet(&all, poses.len(), 128, 4).save(&args[5])?;
    println!("wrote {}", args[5]);
    Ok(())
}
