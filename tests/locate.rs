//! `lernr locate` end to end on a simulated walk (the tiny asset set): pictures of the walk found where they
//! were taken, with the library and through the command line (JSON, picture), both localizers; and bad input — a depth image of another size, no depth on a map without
//! vision-language channels, a blank depth, a map without RNR latents — each refused with a clear message.

mod common;

use std::path::Path;

use lernr::core::geometry::pose::{rigid_inverse, yaw_of};
use lernr::core::image::{save_depth_png, save_rgb_png};
use lernr::map::{save_map, FusionMode, HeightConfig, LatentMap, MapBuilder};
use lernr::models::locator::LocatorNet;
use lernr::query::locate::{angle_difference, LocateConfig, Locator};
use lernr::sim::catalog::AssetLibrary;
use lernr::sim::scene::{prepare, SimConfig};
use lernr::{GridSpec, Pose, RnrModel};

use common::{lernr, lernr_refuses, shared_dir};

struct Setup {
    model: RnrModel,
    map: LatentMap,
    /// Query frames with their `camera_to_map`.
    queries: Vec<(lernr::RgbdFrame, Pose)>,
    intrinsics: lernr::Intrinsics,
    weights: std::path::PathBuf,
    _assets: tempfile::TempDir,
}

fn setup() -> Option<Setup> {
    let shared = shared_dir()?;
    let weights = shared.join("models/rnr/autoenc_large.ckpt");
    let model = RnrModel::load(&weights).unwrap();
    let assets = tempfile::tempdir().unwrap();
    common::tiny_assets::write_tiny_assets(assets.path());
    let library = AssetLibrary::open(assets.path()).unwrap();
    let mut config = SimConfig {
        seed: 4,
        ..SimConfig::default()
    };
    config.walk.frames = 160;
    let sim = prepare(&library, &config).unwrap();
    let frames = sim.camera_frames();
    let intrinsics = sim.config.intrinsics();
    let mut builder = MapBuilder::new(
        &model,
        intrinsics,
        &frames[0].1,
        GridSpec::default(),
        HeightConfig::default(),
        FusionMode::Mean,
    )
    .unwrap();
    for chunk in frames.chunks(8) {
        builder.add_frames(chunk).unwrap();
    }
    let map = builder.finish();
    // Frames the map was built from, after the first look around: each must be found at its own pose (the
    // tiny asset set's boxes are too plain to tell places apart from another walk; `lernr eval
    // --image-queries` measures that on the real catalogue).
    let world_to_map = rigid_inverse(&map.map_to_world);
    let queries = [70, 110, 150]
        .iter()
        .map(|&i| (frames[i].0.clone(), world_to_map * frames[i].1))
        .collect();
    Some(Setup {
        model,
        map,
        queries,
        intrinsics,
        weights,
        _assets: assets,
    })
}

fn errors(pose: &Pose, position_m: (f64, f64), yaw_rad: f64) -> (f64, f64) {
    let d = (position_m.0 - pose[(0, 3)]).hypot(position_m.1 - pose[(2, 3)]);
    (d, angle_difference(yaw_rad, yaw_of(pose)).to_degrees())
}

#[test]
fn pictures_of_the_walk_are_found_where_they_were_taken() {
    let Some(setup) = setup() else { return };
    let learned = LocatorNet::load_default().unwrap();
    let mut locators = vec![(
        "training-free",
        Locator::new(&setup.map, LocateConfig::default()).unwrap(),
    )];
    if let Some(net) = &learned {
        locators.push((
            "learned",
            Locator::learned(&setup.map, LocateConfig::default(), net).unwrap(),
        ));
    }
    for (name, locator) in &locators {
        let mut found = 0;
        for (frame, truth) in &setup.queries {
            let location = locator
                .locate_frame(&setup.model, frame, setup.intrinsics)
                .unwrap();
            let best = location.best().unwrap();
            let (d, a) = errors(truth, best.position_m, best.yaw_rad);
            eprintln!("{name}: {d:.2} m, {a:.0}°, score {:.2}", best.score);
            if d < 1.0 && a < 30.0 {
                found += 1;
            }
            assert!(location.candidates.len() > 1);
            assert_eq!(location.cell_scores.len(), setup.map.grid.num_cells());
        }
        assert_eq!(found, 3, "{name}: {found} of 3 found");
    }
}

fn write_query(dir: &Path, frame: &lernr::RgbdFrame) -> (String, String) {
    let rgb = dir.join("query.png");
    let depth = dir.join("query-depth.png");
    save_rgb_png(&rgb, &frame.rgb, frame.height, frame.width).unwrap();
    save_depth_png(&depth, &frame.depth_m, frame.height, frame.width, 1000.0).unwrap();
    (
        rgb.to_string_lossy().into_owned(),
        depth.to_string_lossy().into_owned(),
    )
}

#[test]
fn locate_through_the_command_line_and_bad_input() {
    let Some(setup) = setup() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let map_path = tmp.path().join("map.safetensors");
    save_map(&setup.map, &map_path).unwrap();
    let map = map_path.to_string_lossy().into_owned();
    let weights = setup.weights.to_string_lossy().into_owned();
    let (frame, truth) = &setup.queries[1];
    let (rgb, depth) = write_query(tmp.path(), frame);
    let out_dir = tmp.path().join("out");
    let out = lernr(&[
        "locate",
        &map,
        &rgb,
        "--depth",
        &depth,
        "--weights",
        &weights,
        "--training-free",
        "-o",
        &out_dir.to_string_lossy(),
        "--json",
    ]);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["answer"], "pose");
    assert_eq!(json["localizer"], "training-free");
    assert_eq!(json["intrinsics_assumed"], true);
    let best = &json["location"]["candidates"][0];
    let (d, a) = errors(
        truth,
        (
            best["position_m"][0].as_f64().unwrap(),
            best["position_m"][1].as_f64().unwrap(),
        ),
        best["yaw_rad"].as_f64().unwrap(),
    );
    assert!(d < 1.0 && a < 30.0, "{d:.2} m, {a:.0}°");
    assert!(out_dir.join("location.png").is_file());
    assert!(out_dir.join("location.json").is_file());
    let text = String::from_utf8_lossy(
        &lernr(&[
            "locate",
            &map,
            &rgb,
            "--depth",
            &depth,
            "--weights",
            &weights,
        ])
        .stdout,
    )
    .into_owned();
    assert!(text.contains("#1 x=") && text.contains("heading"), "{text}");

    // A depth image of another size than the picture.
    let small = tmp.path().join("small-depth.png");
    save_depth_png(&small, &vec![1.0; 32 * 32], 32, 32, 1000.0).unwrap();
    lernr_refuses(
        &[
            "locate",
            &map,
            &rgb,
            "--depth",
            &small.to_string_lossy(),
            "--weights",
            &weights,
        ],
        "must be the same size",
    );
    // No depth, and the map has no vision-language channels to fall back on.
    lernr_refuses(
        &["locate", &map, &rgb, "--weights", &weights],
        "give the picture's depth (--depth)",
    );
    // A blank depth: nothing to place.
    let blank = tmp.path().join("blank-depth.png");
    save_depth_png(
        &blank,
        &vec![0.0; frame.width * frame.height],
        frame.height,
        frame.width,
        1000.0,
    )
    .unwrap();
    lernr_refuses(
        &[
            "locate",
            &map,
            &rgb,
            "--depth",
            &blank.to_string_lossy(),
            "--weights",
            &weights,
        ],
        "no depth reading",
    );
    // A map without RNR latents.
    let empty = LatentMap::new(
        GridSpec::default(),
        32,
        Pose::identity(),
        HeightConfig::default(),
    )
    .unwrap();
    assert!(Locator::new(&empty, LocateConfig::default())
        .err()
        .unwrap()
        .to_string()
        .contains("no RNR latents"));
}
