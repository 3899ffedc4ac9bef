//! The README's picture of a map built from a converted recording: a simulated walk written exactly as the
//! TUM RGB-D benchmark stores a recording (640 × 480-like 4:3 frames at 60° — here 160 × 120 — PNG colour,
//! depth at 5000 units per metre, ground truth as quaternions of the optical centre in OpenCV axes in a z-up
//! world, depth stamped a few milliseconds off its colour image), read back with lernr's TUM reader, world up
//! and camera height estimated from the floor, built into a map, and searched. No real recording is at hand on
//! the machines lernr is developed on; the walk stands in for one.
//!
//! ```sh
//! cargo run --release --example import_figure -- OUT.png [SEED] [QUERY]
//! ```
//! Needs the RNR-Map weights (`$LERNR_RNR_WEIGHTS` or `models/rnr/`), the household model and the simulator's
//! furniture (`scripts/fetch-*.sh`). Panels: the recording's frame that looks most directly at the goal; the map's "QUERY"
//! heatmap (the goal starred); the view rendered from the map at that frame's position, turned to the goal.

use std::fmt::Write as _;

use lernr::core::datasets::{read_recording, DatasetFormat, ReadOptions};
use lernr::core::geometry::pose::{leveling_rotation, Pose};
use lernr::core::image::{rgb_to_image, save_depth_png};
use lernr::core::up::UpChoice;
use lernr::map::picture::score_heatmap;
use lernr::sim::catalog::{default_assets_dir, AssetLibrary};
use lernr::sim::scene::{prepare, SimConfig};
use lernr::tasks::build::{build_map, BuildConfig};
use lernr::{
    find_weights, render_view, start_position_m, QueryConfig, RnrModel, Searcher, VlSource,
};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        (2..=4).contains(&args.len()),
        "usage: import_figure OUT.png [SEED] [QUERY]"
    );
    let seed: u64 = args.get(2).map_or(Ok(3), |s| s.parse())?;
    let query = args.get(3).map_or("bed", String::as_str);
    let library = AssetLibrary::open(default_assets_dir())?;
    let mut config = SimConfig {
        seed,
        width_px: 160,
        height_px: 120,
        hfov_deg: 60.0,
        ..SimConfig::default()
    };
    config.walk.frames = 150;
    let sim = prepare(&library, &config)?;
    let frames = sim.camera_frames();

    // The walk in TUM's layout: z-up world, OpenCV camera axes, quaternions, depth stamped 5 ms late.
    let dir = tempfile::tempdir()?;
    let src = dir.path().join("rgbd_dataset_lernr_sim");
    std::fs::create_dir_all(src.join("rgb"))?;
    std::fs::create_dir_all(src.join("depth"))?;
    let mut z_up = Pose::identity();
    z_up.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&leveling_rotation(&[0.0, 0.0, 1.0]).transpose());
    let flip = Pose::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
    let (mut rgb_txt, mut depth_txt, mut gt) = (String::new(), String::new(), String::new());
    for (i, (frame, camera_to_world)) in frames.iter().enumerate() {
        let t = 1_305_031_102.0 + i as f64 / 30.0;
        let (rgb, depth) = (
            format!("rgb/{t:.6}.png"),
            format!("depth/{:.6}.png", t + 0.005),
        );
        rgb_to_image(&frame.rgb, frame.height, frame.width).save(src.join(&rgb))?;
        save_depth_png(
            &src.join(&depth),
            &frame.depth_m,
            frame.height,
            frame.width,
            5000.0,
        )?;
        writeln!(rgb_txt, "{t:.6} {rgb}")?;
        writeln!(depth_txt, "{:.6} {depth}", t + 0.005)?;
        let p = z_up * camera_to_world * flip;
        let q = nalgebra::UnitQuaternion::from_matrix(&p.fixed_view::<3, 3>(0, 0).into_owned());
        writeln!(
            gt,
            "{t:.6} {:.6} {:.6} {:.6} {:.7} {:.7} {:.7} {:.7}",
            p[(0, 3)],
            p[(1, 3)],
            p[(2, 3)],
            q.i,
            q.j,
            q.k,
            q.w
        )?;
    }
    std::fs::write(src.join("rgb.txt"), rgb_txt)?;
    std::fs::write(src.join("depth.txt"), depth_txt)?;
    std::fs::write(src.join("groundtruth.txt"), gt)?;

    // Read back as any TUM recording, up and camera height from the floor, into a map.
    let intr = config.intrinsics();
    let (trajectory, report) = read_recording(
        DatasetFormat::Tum,
        &src,
        &ReadOptions {
            intrinsics: Some([intr.fx, intr.fy, intr.cx, intr.cy]),
            ..ReadOptions::default()
        },
    )?;
    let model = RnrModel::load(&find_weights(None)?)?;
    let vl = VlSource::household_default().load()?;
    let map = build_map(
        &trajectory,
        &model,
        Some((vl.as_ref(), vl.default_vl_mode())),
        &BuildConfig {
            up: Some(UpChoice::Auto),
            camera_height_from_floor: true,
            ..BuildConfig::default()
        },
        &|_, _| {},
    )?;
    let estimate = map.world_up.estimate.expect("auto records its estimate");
    println!(
        "read {} of {} frames; world up {:?} (floor normal {:.4?}, RMS {:.1} mm), camera {:.3} m above the floor \
         (the walk's: {} m); {} cells observed",
        report.read,
        report.listed,
        map.world_up.up,
        estimate.floor_normal,
        1000.0 * estimate.residual_m,
        map.height_config.camera_height_m,
        config.walk.camera_height_m,
        map.observed_cells()
    );

    let searcher = Searcher::new(vl.as_ref(), QueryConfig::for_model(vl.as_ref(), None, None))?;
    let found = searcher.search_text(&map, query, start_position_m(&map, None)?)?;
    let stars: Vec<(usize, usize)> = found.goal().map(|g| g.cell).into_iter().collect();
    let mut heatmap = score_heatmap(
        &map,
        &found.scores,
        &map.rnr_count,
        &stars,
        &format!("\"{query}\" on the map of a TUM-layout recording"),
    );
    // The recording's frame that looks most directly at the goal from 1.5 to 4 m, and the view rendered from the
    // map at that frame's position turned exactly towards the goal.
    let goal = found.goal().map_or((0.0, 0.0), |g| g.position_m);
    let (i, _) = map
        .frame_poses
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let (dx, dz) = (goal.0 - p[(0, 3)], goal.1 - p[(2, 3)]);
            let d = dx.hypot(dz);
            // cos of the angle between the camera's forward (-z column) and the goal's direction.
            let facing = (-p[(0, 2)] * dx - p[(2, 2)] * dz) / d.max(1e-9);
            (1.5..=4.0).contains(&d).then_some((i, facing))
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((0, 0.0));
    let at = map.frame_poses[i];
    let (x, z) = (at[(0, 3)], at[(2, 3)]);
    let facing =
        lernr::core::geometry::pose::yaw_pose(x, 0.0, z, (-(goal.0 - x)).atan2(-(goal.1 - z)));
    let view = render_view(&model, &map, &facing, 64)?;
    let render = rgb_to_image(&view.rgb, view.rgb_res, view.rgb_res);
    let taken = &trajectory.load_frame(i)?;
    let first = rgb_to_image(&taken.rgb, taken.height, taken.width);
    let side = heatmap.height();
    let scale = |img: &image::RgbImage| {
        let w = img.width() * side / img.height();
        image::imageops::resize(img, w, side, image::imageops::FilterType::Triangle)
    };
    let panels = [scale(&first), std::mem::take(&mut heatmap), scale(&render)];
    let width: u32 = panels.iter().map(|p| p.width() + 8).sum();
    let mut out = image::RgbImage::from_pixel(width, side, image::Rgb([255, 255, 255]));
    let mut x = 0;
    for p in &panels {
        image::imageops::replace(&mut out, p, x as i64, 0);
        x += p.width() + 8;
    }
    out.save(&args[1])?;
    println!("wrote {}", args[1]);
    Ok(())
}
