//! The default household model on a simulated apartment furnished from the real Sweet Home 3D libraries
//! (scripts/fetch-assets.sh; CI fetches them and fails without them): answers judged against the simulator's
//! ground truth (`scene.json`, the layout and meshes), not against lernr's own output.
//! Needs ../shared (RNR weights), models/minilm and models/efficientnet-lite0.

mod common;

use std::path::Path;

use common::{lernr, model_dir, real_assets_dir, shared_dir};
use lernr::map::{load_map, HeightConfig};
use lernr::sim::catalog::AssetLibrary;
use lernr::sim::classes::Split;
use lernr::sim::scene::{prepare, SimConfig};
use lernr::tasks::eval::obstacle_at;

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// The apartment of these checks: a fixed seed outside the evaluation's test (7000–7009) and validation
/// (8000–8009) seeds. (Seed 12 passes the same checks; neither is an evaluation figure.)
const SEED: u64 = 11;
const FRAMES: usize = 200;

/// Distance from `xz` to the axis-aligned rectangle `[min, max]`, metres (0 inside).
fn distance_to_box(xz: [f64; 2], min: [f64; 2], max: [f64; 2]) -> f64 {
    let dx = (min[0] - xz[0]).max(xz[0] - max[0]).max(0.0);
    let dz = (min[1] - xz[1]).max(xz[1] - max[1]).max(0.0);
    dx.hypot(dz)
}

/// The RNR weights and the real furniture, when they and the household model's networks are there.
fn inputs() -> Option<(std::path::PathBuf, std::path::PathBuf)> {
    let (shared, assets) = (shared_dir()?, real_assets_dir()?);
    models_present().then(|| (shared.join("models/rnr/autoenc_large.ckpt"), assets))
}

fn models_present() -> bool {
    model_dir(
        "LERNR_MINILM",
        "models/minilm",
        "model.safetensors",
        "scripts/fetch-minilm.sh",
    )
    .is_some()
        && model_dir(
            "LERNR_EFFICIENTNET_DIR",
            "models/efficientnet-lite0",
            "model.safetensors",
            "scripts/fetch-efficientnet.sh",
        )
        .is_some()
}

/// Pixels of each object class in the walk's instance images (`scene.json` ids; the simulator's ground truth).
fn seen_pixels(sim: &Path, scene: &serde_json::Value) -> std::collections::HashMap<String, usize> {
    let class_of: std::collections::HashMap<u64, String> = scene["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            (
                o["instance_id"].as_u64().unwrap(),
                o["class"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let mut seen = std::collections::HashMap::new();
    for entry in std::fs::read_dir(sim.join("instance")).unwrap() {
        let img = image::open(entry.unwrap().path()).unwrap().into_luma16();
        for p in img.pixels() {
            if let Some(class) = class_of.get(&(p[0] as u64)) {
                *seen.entry(class.clone()).or_insert(0) += 1;
            }
        }
    }
    seen
}

/// World-axis footprints `(min, max)` of the objects of `class` in `scene.json`.
fn footprints(scene: &serde_json::Value, class: &str) -> Vec<([f64; 2], [f64; 2])> {
    scene["objects"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|o| o["class"] == class)
        .map(|o| {
            let (lo, hi) = (&o["box_min_m"], &o["box_max_m"]);
            (
                [lo[0].as_f64().unwrap(), lo[2].as_f64().unwrap()],
                [hi[0].as_f64().unwrap(), hi[2].as_f64().unwrap()],
            )
        })
        .collect()
}

/// The paper's ObjectNav classes, as `scene.json` names them.
const OBJECTNAV: [&str; 6] = ["chair", "couch", "potted_plant", "bed", "toilet", "tv"];
/// A class counts as well seen from this many pixels of the walk's 128² frames (about a third of a frame).
const WELL_SEEN_PIXELS: usize = 5000;

/// `lernr sim` → `lernr build` (household model, its default dense mode) → `lernr query` for every ObjectNav
/// class the walk saw well: each top goal lies within 1 m of an object of its class in `scene.json`. Then
/// `lernr go` to the first: no point of the path lies inside a wall or under furniture of the simulator's ground
/// truth.
#[test]
fn the_default_model_finds_what_the_walk_saw_in_a_real_apartment() {
    let Some((weights, assets)) = inputs() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let sim = tmp.path().join("sim");
    lernr(&[
        "sim",
        "--seed",
        &SEED.to_string(),
        "--split",
        "eval",
        "-o",
        &s(&sim),
        "--frames",
        &FRAMES.to_string(),
        "--assets",
        &s(&assets),
    ]);
    let scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sim.join("scene.json")).unwrap()).unwrap();
    let seen = seen_pixels(&sim, &scene);
    let classes: Vec<&str> = OBJECTNAV
        .into_iter()
        .filter(|c| seen.get(*c).copied().unwrap_or(0) >= WELL_SEEN_PIXELS)
        .collect();
    assert!(
        classes.len() >= 2,
        "the walk sees ObjectNav objects: {seen:?}"
    );

    let map_path = tmp.path().join("map.safetensors");
    lernr(&[
        "build",
        &s(&sim),
        "-o",
        &s(&map_path),
        "--weights",
        &s(&weights),
    ]);
    let map = load_map(&map_path).unwrap();
    for class in &classes {
        let phrase = class.replace('_', " ");
        let out = lernr(&["query", &s(&map_path), &phrase, "--json"]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let goal = &v[0]["candidates"][0]["position_m"];
        let (x, z) = (goal[0].as_f64().unwrap(), goal[1].as_f64().unwrap());
        let world = map.map_to_world * nalgebra::Vector4::new(x, 0.0, z, 1.0);
        let d = footprints(&scene, class)
            .iter()
            .map(|(lo, hi)| distance_to_box([world[0], world[2]], *lo, *hi))
            .fold(f64::INFINITY, f64::min);
        eprintln!(
            "{phrase}: {} pixels seen, top goal {d:.2} m from it",
            seen[*class]
        );
        assert!(
            d < 1.0,
            "the top goal for '{phrase}' is {d:.2} m from the nearest one (map frame {x:.2}, {z:.2})"
        );
    }

    // The way to the first never enters a true obstacle.
    let go = tmp.path().join("go");
    lernr(&[
        "go",
        &s(&map_path),
        &classes[0].replace('_', " "),
        "--res",
        "16",
        "-o",
        &s(&go),
        "--weights",
        &s(&weights),
    ]);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(go.join("summary.json")).unwrap()).unwrap();
    let points = summary["legs"][0]["leg"]["path"]["points_m"]
        .as_array()
        .unwrap();
    assert!(points.len() > 1, "a path of several cells: {points:?}");
    let library = AssetLibrary::open(&assets).unwrap();
    let mut config = SimConfig {
        seed: SEED,
        split: Split::Eval,
        ..SimConfig::default()
    };
    config.walk.frames = FRAMES;
    let truth = prepare(&library, &config).unwrap();
    // The same apartment as `lernr sim` wrote: its objects' boxes as in scene.json.
    let objects = scene["objects"].as_array().unwrap();
    assert_eq!(truth.layout.objects.len(), objects.len());
    for (o, j) in truth.layout.objects.iter().zip(objects) {
        let f = o.footprint();
        assert!(
            (f.min[0] - j["box_min_m"][0].as_f64().unwrap()).abs() < 1e-9,
            "{j}"
        );
        assert!(
            (f.max[1] - j["box_max_m"][2].as_f64().unwrap()).abs() < 1e-9,
            "{j}"
        );
    }
    for p in points {
        let (x, z) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
        let w = map.map_to_world * nalgebra::Vector4::new(x, 0.0, z, 1.0);
        let hit = obstacle_at(
            &truth.layout,
            &truth.world,
            [w[0], w[2]],
            HeightConfig::default().robot_height_m,
        );
        assert!(hit.is_none(), "path point ({x:.2}, {z:.2}) lies in {hit:?}");
    }
}

/// `lernr eval` on the same apartment: the oracle (ground-truth instance ids splatted into the map) succeeds on
/// every class the walk saw, and every path preview stays clear of true obstacles (and ends within 1 m of its goal
/// cell, the planner's own distance).
#[test]
fn eval_oracle_succeeds_and_previews_stay_clear_on_a_real_apartment() {
    let Some((weights, assets)) = inputs() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("eval");
    lernr(&[
        "eval",
        "--scenes",
        "1",
        "--seed",
        &SEED.to_string(),
        "--frames",
        &FRAMES.to_string(),
        "--assets",
        &s(&assets),
        "--weights",
        &s(&weights),
        "--previews",
        "-o",
        &s(&out),
    ]);
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let episodes = results["scenes"][0]["episodes"].as_array().unwrap();
    let oracle: Vec<&serde_json::Value> = episodes
        .iter()
        .filter(|e| e["method"] == "oracle" && e["class_observed"] == true)
        .collect();
    assert!(
        oracle.len() >= 3,
        "the walk sees several classes: {oracle:?}"
    );
    for e in &oracle {
        assert_eq!(e["score"]["success"], true, "oracle failed: {e}");
    }
    let previews = results["previews"].as_array().unwrap();
    assert!(
        !previews.is_empty(),
        "the map query finds an ObjectNav object to preview"
    );
    for p in previews {
        assert_eq!(p["cells_in_obstacles"], 0, "{p}");
        assert!(p["end_to_goal_m"].as_f64().unwrap() < 1.0, "{p}");
    }
}
