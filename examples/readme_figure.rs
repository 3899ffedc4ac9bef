//! The README's picture: input frames of a trajectory (top), RNR-Map renders of the same poses from the map
//! built on them (middle), rendered depth (bottom), and extra columns for novel poses.
//!
//! `cargo run --release --example readme_figure -- TRAJ_DIR WEIGHTS OUT.png [x,z,yaw_deg ...]`

use lernr::core::geometry::pose::PoseArg;
use lernr::core::geometry::GridSpec;
use lernr::core::image::rgb_to_image;
use lernr::core::trajectory::Trajectory;
use lernr::map::render::render_view;
use lernr::map::{FusionMode, HeightConfig, MapBuilder};
use lernr::models::RnrModel;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        anyhow::bail!("usage: readme_figure TRAJ_DIR WEIGHTS OUT.png [x,z,yaw_deg ...]");
    }
    let traj = Trajectory::open(&args[1])?;
    let model = RnrModel::load(&args[2])?;
    let frames: Vec<_> = (0..traj.len())
        .map(|i| Ok((traj.load_frame(i)?, traj.frames[i].camera_to_world)))
        .collect::<lernr::Result<_>>()?;
    let mut builder = MapBuilder::new(
        &model,
        traj.intrinsics,
        &frames[0].1,
        GridSpec::default(),
        HeightConfig::default(),
        FusionMode::Mean,
    )?;
    builder.add_frames(&frames)?;
    let map = builder.finish();
    let mut poses: Vec<_> = map.frame_poses.clone();
    for a in &args[4..] {
        poses.push(PoseArg::parse(a)?.camera_to_map(&map.map_to_world));
    }
    let blank = image::RgbImage::from_pixel(8, 8, image::Rgb([255, 255, 255]));
    let (mut top, mut mid, mut bottom) = (vec![], vec![], vec![]);
    for (i, pose) in poses.iter().enumerate() {
        top.push(match frames.get(i) {
            Some((f, _)) => rgb_to_image(&f.rgb, f.height, f.width),
            None => blank.clone(),
        });
        let view = render_view(&model, &map, pose, 64)?;
        mid.push(rgb_to_image(&view.rgb, view.rgb_res, view.rgb_res));
        bottom.push(image::RgbImage::from_fn(64, 64, |x, y| {
            let d = view.depth_m[(y * 64 + x) as usize] / model.config.far_m as f32;
            image::Rgb(lernr::core::draw::colormap(1.0 - d))
        }));
    }
    let cols = poses.len();
    let all: Vec<_> = top.into_iter().chain(mid).chain(bottom).collect();
    lernr::core::draw::contact_sheet(&all, cols, 128, 4).save(&args[3])?;
    println!("wrote {}", args[3]);
    Ok(())
}
