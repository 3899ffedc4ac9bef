//! The command-line path: fixture frames written as a `lernr-trajectory/1` folder, `lernr build`, and the map
//! file compared with what the library builds from the same (quantized) frames; then `render` and `info`.

mod common;

use std::path::Path;
use std::process::Command;

use common::{lernr, lernr_refuses, shared_dir, Fixture};
use lernr::core::geometry::GridSpec;
use lernr::core::trajectory::Trajectory;
use lernr::map::{load_map, FusionMode, HeightConfig, MapBuilder};
use lernr::models::RnrModel;

#[test]
fn build_render_info_through_the_cli() {
    let Some(shared) = shared_dir() else { return };
    let fx = Fixture::load(&shared.join("fixtures/rnr/large.safetensors"));
    let weights = shared.join("models/rnr/autoenc_large.ckpt");
    let tmp = tempfile::tempdir().unwrap();
    let traj_dir = tmp.path().join("traj");
    common::write_fixture_trajectory(&fx, 128, 4, &traj_dir, false);
    let map_path = tmp.path().join("map.safetensors");
    lernr(&[
        "build",
        traj_dir.to_str().unwrap(),
        "-o",
        map_path.to_str().unwrap(),
        "--weights",
        weights.to_str().unwrap(),
        "--no-vl",
    ]);

    // The library on the same quantized frames.
    let traj = Trajectory::open(&traj_dir).unwrap();
    let model = RnrModel::load(&weights).unwrap();
    let frames: Vec<_> = (0..traj.len())
        .map(|i| (traj.load_frame(i).unwrap(), traj.frames[i].camera_to_world))
        .collect();
    let mut builder = MapBuilder::new(
        &model,
        traj.intrinsics,
        &frames[0].1,
        GridSpec::default(),
        HeightConfig::default(),
        FusionMode::Mean,
    )
    .unwrap();
    builder.add_frames(&frames).unwrap();
    let want = builder.finish();
    let got = load_map(&map_path).unwrap();
    assert_eq!(got.rnr_count, want.rnr_count, "rnr_count differs");
    assert_eq!(got.rnr, want.rnr, "rnr differs");
    assert_eq!(got.heights, want.heights);
    assert_eq!(got.frame_poses.len(), 4);
    assert!(got.observed_cells() > 200);
    // render: PNG of the right size, depth PNG, raw tensors
    let png = tmp.path().join("view.png");
    let depth = tmp.path().join("depth.png");
    let raw = tmp.path().join("view.safetensors");
    lernr(&[
        "render",
        map_path.to_str().unwrap(),
        "--pose",
        "0,0,0",
        "-o",
        png.to_str().unwrap(),
        "--depth",
        depth.to_str().unwrap(),
        "--raw",
        raw.to_str().unwrap(),
        "--res",
        "32",
        "--weights",
        weights.to_str().unwrap(),
    ]);
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (32, 32));
    assert!(matches!(
        image::open(&depth).unwrap(),
        image::DynamicImage::ImageLuma16(_)
    ));
    let raw_bytes = std::fs::read(&raw).unwrap();
    let st = safetensors::SafeTensors::deserialize(&raw_bytes).unwrap();
    assert_eq!(st.tensor("rgb").unwrap().shape(), &[3, 32, 32]);

    // info --json
    let out = lernr(&["info", map_path.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["frames"], 4);
    assert_eq!(
        v["observed_cells"].as_u64().unwrap() as usize,
        got.observed_cells()
    );
}

#[test]
fn cli_reports_bad_input_clearly() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_lernr"))
        .args([
            "build",
            tmp.path().to_str().unwrap(),
            "-o",
            "x.safetensors",
            "--weights",
            "nope.ckpt",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("trajectory.json"), "stderr: {err}");
    let out = Command::new(env!("CARGO_BIN_EXE_lernr"))
        .args([
            "info",
            tmp.path().join("missing.safetensors").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.safetensors"));
}

#[test]
fn query_and_clip_commands() {
    let Some(shared) = shared_dir() else { return };
    let fx = Fixture::load(&shared.join("fixtures/rnr/large.safetensors"));
    let weights = shared.join("models/rnr/autoenc_large.ckpt");
    let clip = shared.join("fixtures/clip-tiny");
    let tok = shared.join("models/clip/tokenizer.json");
    let tmp = tempfile::tempdir().unwrap();
    let traj_dir = tmp.path().join("traj");
    common::write_fixture_trajectory(&fx, 128, 4, &traj_dir, false);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    for mode in ["global", "dense"] {
        let map = tmp.path().join(format!("map-{mode}.safetensors"));
        lernr(&[
            "build",
            &s(&traj_dir),
            "-o",
            &s(&map),
            "--weights",
            &s(&weights),
            "--clip",
            &s(&clip),
            "--tokenizer",
            &s(&tok),
            "--vl-mode",
            mode,
        ]);
        let m = load_map(&map).unwrap();
        let vl = m.vl.as_ref().expect("vl channels");
        assert_eq!(vl.data.len(), 64 * 128 * 128);
        assert_eq!(
            vl.count.iter().filter(|&&c| c > 0).count(),
            m.observed_cells(),
            "VL and RNR see the same cells"
        );
        let heat = tmp.path().join("heat.png");
        let out = lernr(&[
            "query",
            &s(&map),
            "couch, a red box",
            "--tokenizer",
            &s(&tok),
            "--candidates",
            "3",
            "-o",
            &s(&heat),
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v.as_array().unwrap().len(), 2);
        assert_eq!(
            v[1]["from_m"], v[0]["candidates"][0]["position_m"],
            "the second item starts at the first goal"
        );
        assert!(image::open(&heat).is_ok() && image::open(tmp.path().join("heat-2.png")).is_ok());
        let img = shared.join("fixtures/images/coffee.png");
        lernr(&[
            "query",
            &s(&map),
            "--image",
            &s(&img),
            "--tokenizer",
            &s(&tok),
        ]);
        // a map without VL channels cannot be queried
        let plain = tmp.path().join("plain.safetensors");
        lernr(&[
            "build",
            &s(&traj_dir),
            "-o",
            &s(&plain),
            "--weights",
            &s(&weights),
            "--no-vl",
        ]);
        let out = Command::new(env!("CARGO_BIN_EXE_lernr"))
            .args(["query", &s(&plain), "couch"])
            .output()
            .unwrap();
        assert!(!out.status.success());
        assert!(String::from_utf8_lossy(&out.stderr).contains("no vision-language channels"));
    }
    // clip text / image
    let emb = tmp.path().join("t.safetensors");
    lernr(&[
        "clip",
        "text",
        "--clip",
        &s(&clip),
        "--tokenizer",
        &s(&tok),
        "a couch",
        "a chair",
        "-o",
        &s(&emb),
    ]);
    let bytes = std::fs::read(&emb).unwrap();
    assert_eq!(
        safetensors::SafeTensors::deserialize(&bytes)
            .unwrap()
            .tensor("text_embeds")
            .unwrap()
            .shape(),
        &[2, 64]
    );
    let dense = tmp.path().join("d.safetensors");
    let img = shared.join("fixtures/images/chelsea.png");
    lernr(&[
        "clip",
        "image",
        "--clip",
        &s(&clip),
        "--tokenizer",
        &s(&tok),
        &s(&img),
        "--dense",
        "--size",
        "448",
        "-o",
        &s(&dense),
    ]);
    let bytes = std::fs::read(&dense).unwrap();
    assert_eq!(
        safetensors::SafeTensors::deserialize(&bytes)
            .unwrap()
            .tensor("dense")
            .unwrap()
            .shape(),
        &[1, 14, 14, 64]
    );
    let out = lernr(&[
        "clip",
        "image",
        "--clip",
        &s(&clip),
        "--tokenizer",
        &s(&tok),
        &s(&img),
        "--text",
        "a cat",
        "--text",
        "a rocket",
    ]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("cosine"));
    // The empty query is refused as such, on a map that answers other queries (built above).
    let map = tmp.path().join("map-global.safetensors");
    lernr_refuses(
        &["query", &s(&map), "", "--tokenizer", &s(&tok)],
        "the query is empty",
    );
}

/// `lernr sim` → `lernr build` on the tiny generated asset set; `lernr classes`; bad simulator input.
#[test]
fn sim_then_build_through_the_cli() {
    let assets = tempfile::tempdir().unwrap();
    common::tiny_assets::write_tiny_assets(assets.path());
    let out_dir = tempfile::tempdir().unwrap();
    let sim_dir = out_dir.path().join("sim");
    let a = assets.path().to_str().unwrap();
    let s = sim_dir.to_str().unwrap();
    let out = lernr(&[
        "sim", "--seed", "4", "--split", "eval", "-o", s, "--frames", "24", "--size", "64",
        "--assets", a,
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("wrote 24 frames (64x64, 90° field of view)"),
        "{stdout}"
    );
    for f in [
        "trajectory.json",
        "scene.json",
        "scene.png",
        "frames.png",
        "instance/000023.png",
    ] {
        assert!(sim_dir.join(f).is_file(), "{f} missing");
    }
    let traj = Trajectory::open(&sim_dir).unwrap();
    assert_eq!((traj.len(), traj.intrinsics.width), (24, 64));

    let out = lernr(&["classes", "--assets", a]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("potted_plant") && text.contains("47 catalogue models"),
        "{text}"
    );

    if let Some(shared) = shared_dir() {
        let weights = shared.join("models/rnr/autoenc_large.ckpt");
        let map = out_dir.path().join("sim.safetensors");
        lernr(&[
            "build",
            s,
            "-o",
            map.to_str().unwrap(),
            "--weights",
            weights.to_str().unwrap(),
        ]);
        let map = load_map(&map).unwrap();
        assert_eq!(map.frame_poses.len(), 24);
        assert!(
            map.rnr_count.iter().filter(|&&c| c > 0).count() > 50,
            "the walk covers map cells"
        );
    }

    // Bad input: no assets, an unknown split.
    let empty = tempfile::tempdir().unwrap();
    let fails_with = |args: &[&str], message: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_lernr"))
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(message),
            "lernr {args:?}: {err}"
        );
    };
    fails_with(
        &["sim", "-o", s, "--assets", empty.path().to_str().unwrap()],
        "fetch-assets.sh",
    );
    fails_with(
        &["sim", "-o", s, "--split", "test", "--assets", a],
        "unknown split",
    );
    fails_with(
        &["sim", "-o", s, "--frames", "0", "--assets", a],
        "at least one frame",
    );
}
