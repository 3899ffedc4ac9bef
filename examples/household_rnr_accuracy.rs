//! How the household model fares on RNR-Map renders (blurry, 64 × 64) against the simulator's true frames at
//! the same poses: eval-split scenes are walked, mapped with the RNR autoencoder, every 5th pose is rendered
//! from the map, upsampled to 128 px and scored with the true frame's labels (patch labels and object crops).
//!
//! `cargo run --release --features train --example household_rnr_accuracy -- ASSETS RNR_WEIGHTS [SCENES] [FRAMES]`

use candle_core::Device;
use lernr::core::geometry::pose::{rigid_inverse, Pose};
use lernr::core::image::resize_bilinear;
use lernr::map::{FusionMode, HeightConfig, MapBuilder};
use lernr::models::household::DEFAULT_HOUSEHOLD_DIR;
use lernr::models::minilm::DEFAULT_MINILM_DIR;
use lernr::models::RnrModel;
use lernr::sim::classes::{ObjectClass, Split};
use lernr::sim::dataset::frame_labels;
use lernr::sim::scene::{prepare, to_rgbd, SimConfig};
use lernr::tasks::train::household::{crop_resized, evaluate, label_embeddings, Sample};
use lernr::vl::HouseholdVl;

fn main() -> lernr::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let assets = args.get(1).cloned().unwrap_or_else(|| {
        lernr::sim::catalog::default_assets_dir()
            .display()
            .to_string()
    });
    let weights = args
        .get(2)
        .cloned()
        .unwrap_or_else(|| "models/rnr/autoenc_large.ckpt".into());
    let scenes: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(2);
    let frames: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(300);
    let library = lernr::sim::catalog::AssetLibrary::open(std::path::Path::new(&assets))?;
    let model = RnrModel::load(std::path::Path::new(&weights))?;
    let vl = HouseholdVl::load(DEFAULT_HOUSEHOLD_DIR.as_ref(), DEFAULT_MINILM_DIR.as_ref())?;
    let labels = label_embeddings(&vl.text, &Device::Cpu)?;
    let size = vl.tower.config.image_size;
    let grid = vl.tower.config.grid();
    let (mut true_frames, mut true_crops, mut rnr_frames, mut rnr_crops) =
        (vec![], vec![], vec![], vec![]);
    for s in 0..scenes {
        let mut cfg = SimConfig {
            seed: 5000 + s,
            split: Split::Eval,
            ..SimConfig::default()
        };
        cfg.walk.frames = frames;
        let sim = prepare(&library, &cfg)?;
        let poses: Vec<Pose> = sim
            .states
            .iter()
            .map(|st| st.camera_to_world(cfg.walk.camera_height_m))
            .collect();
        let rendered: Vec<_> = (0..poses.len()).map(|i| sim.render_frame(i)).collect();
        let mut builder = MapBuilder::new(
            &model,
            cfg.intrinsics(),
            &poses[0],
            lernr::core::geometry::GridSpec::new(128, 0.25)?,
            HeightConfig::default(),
            FusionMode::Mean,
        )?;
        for (chunk, pchunk) in rendered.chunks(8).zip(poses.chunks(8)) {
            let batch: Vec<_> = chunk
                .iter()
                .map(to_rgbd)
                .zip(pchunk.iter().copied())
                .collect();
            builder.add_frames(&batch)?;
        }
        let map = builder.finish();
        let world_to_map = rigid_inverse(&map.map_to_world);
        for i in (0..poses.len()).step_by(5) {
            let frame = &rendered[i];
            let st = sim.states[i];
            let fl = frame_labels(&sim.layout, frame, grid, [st.x, st.z]);
            let truth = to_rgbd(frame).rgb;
            let view =
                lernr::map::render::render_view(&model, &map, &(world_to_map * poses[i]), 64)?;
            let up = resize_bilinear(&view.rgb, 3, view.rgb_res, view.rgb_res, size, size);
            for (rgb, frames_out, crops_out) in [
                (&truth, &mut true_frames, &mut true_crops),
                (&up, &mut rnr_frames, &mut rnr_crops),
            ] {
                for c in &fl.crops {
                    crops_out.push(Sample {
                        rgb: crop_resized(rgb, size, c.bbox, size),
                        patch_labels: vec![],
                        class: ObjectClass::ALL
                            .iter()
                            .position(|k| *k == c.class)
                            .map(|p| p as u16),
                        object_mask: Vec::new(),
                    });
                }
                frames_out.push(Sample {
                    rgb: rgb.clone(),
                    patch_labels: fl.patch_labels.clone(),
                    class: None,
                    object_mask: Vec::new(),
                });
            }
        }
        eprintln!("scene {} done", 5000 + s);
    }
    let t = evaluate(&vl.tower, &true_frames, &true_crops, &labels)?;
    let r = evaluate(&vl.tower, &rnr_frames, &rnr_crops, &labels)?;
    println!("| input | frames | crops | crop top-1 | patch accuracy | object patches |\n|---|---:|---:|---:|---:|---:|");
    for (name, a, n, c) in [
        ("simulator frames", &t, true_frames.len(), true_crops.len()),
        (
            "RNR-Map renders (64 px, upsampled)",
            &r,
            rnr_frames.len(),
            rnr_crops.len(),
        ),
    ] {
        println!(
            "| {name} | {n} | {c} | {:.3} | {:.3} | {:.3} |",
            a.crop_top1, a.patch, a.object_patch
        );
    }
    Ok(())
}
