//! The language path through the CLI with lernr's own household model (the default backend) on a simulated
//! walk over the tiny asset set: `sim` → `build` (household, dense) → `info`, `query`, `go`, `ask`, `eval`
//! (deterministic), and the backend mismatch error. Needs ../shared (RNR weights) and models/minilm.

mod common;

use std::path::Path;
use std::process::Command;

use common::{lernr, lernr_refuses, model_dir, shared_dir};

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

#[test]
fn household_backend_end_to_end() {
    let Some(shared) = shared_dir() else { return };
    let Some(minilm_dir) = model_dir(
        "LERNR_MINILM",
        "models/minilm",
        "model.safetensors",
        "scripts/fetch-minilm.sh",
    ) else {
        return;
    };
    let weights = shared.join("models/rnr/autoenc_large.ckpt");
    let assets = tempfile::tempdir().unwrap();
    common::tiny_assets::write_tiny_assets(assets.path());
    let tmp = tempfile::tempdir().unwrap();
    let sim = tmp.path().join("sim");
    let a = s(assets.path());
    lernr(&[
        "sim",
        "--seed",
        "2",
        "--split",
        "eval",
        "-o",
        &s(&sim),
        "--frames",
        "40",
        "--assets",
        &a,
    ]);
    let map = tmp.path().join("map.safetensors");
    lernr(&[
        "build",
        &s(&sim),
        "-o",
        &s(&map),
        "--weights",
        &s(&weights),
        "--vl-mode",
        "dense",
    ]);
    let info = String::from_utf8_lossy(&lernr(&["info", &s(&map)]).stdout).to_string();
    assert!(info.contains("household"), "{info}");

    // query: the recorded backend is found without flags; each candidate is an observed cell, at that cell's
    // centre in the map frame (0.25 m cells, the map centred on the first camera).
    let out = lernr(&["query", &s(&map), "bed", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let loaded = lernr::map::load_map(&map).unwrap();
    let size = loaded.grid.size_cells;
    let candidates = v[0]["candidates"].as_array().unwrap();
    assert!(!candidates.is_empty(), "{v}");
    for c in candidates {
        let (r, q) = (
            c["cell"][0].as_u64().unwrap() as usize,
            c["cell"][1].as_u64().unwrap() as usize,
        );
        assert!(loaded.vl.as_ref().unwrap().count[r * size + q] > 0, "{c}");
        let centre = |i: usize| (i as f64 + 0.5 - size as f64 / 2.0) * 0.25;
        assert!(
            (c["position_m"][0].as_f64().unwrap() - centre(r)).abs() < 1e-9,
            "{c}"
        );
        assert!(
            (c["position_m"][1].as_f64().unwrap() - centre(q)).abs() < 1e-9,
            "{c}"
        );
    }

    // go: path GIF, top-down, saliency, summary (tiny renders to stay quick).
    let go = tmp.path().join("go");
    lernr(&[
        "go",
        &s(&map),
        "bed",
        "--res",
        "16",
        "-o",
        &s(&go),
        "--weights",
        &s(&weights),
        "--heading-window",
        "360",
    ]);
    for f in [
        "path.gif",
        "topdown.png",
        "saliency.png",
        "summary.json",
        "frames/000.png",
    ] {
        assert!(go.join(f).is_file(), "{f} missing");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(go.join("summary.json")).unwrap()).unwrap();
    let leg = &summary["legs"][0];
    // The path: 8-connected steps between cell centres, its length their sum, ending where it says it does.
    let points: Vec<(f64, f64)> = leg["leg"]["path"]["points_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
        .collect();
    assert!(points.len() > 1, "a path of several cells: {points:?}");
    let steps: Vec<f64> = points
        .windows(2)
        .map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1))
        .collect();
    assert!(
        steps
            .iter()
            .all(|d| (d - 0.25).abs() < 1e-9 || (d - 0.25 * 2f64.sqrt()).abs() < 1e-9),
        "{steps:?}"
    );
    let length = leg["path_length_m"].as_f64().unwrap();
    assert!(
        (length - steps.iter().sum::<f64>()).abs() < 1e-6,
        "{length} vs {steps:?}"
    );
    // The paper's full turn: 12 coarse headings + 2 per refinement level, then the pitch.
    assert_eq!(leg["headings_tried"].as_u64().unwrap(), 12 + 2 * 4);
    // The final view was rendered from the path's end at the heading and pitch the summary reports
    // (forward = (−sin yaw · cos pitch, sin pitch, −cos yaw · cos pitch) in the map frame).
    let last: Vec<f64> = leg["leg"]["poses_map"]
        .as_array()
        .unwrap()
        .last()
        .unwrap()
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let end = points.last().unwrap();
    assert!(
        (last[3] - end.0).abs() < 1e-9 && (last[11] - end.1).abs() < 1e-9,
        "{last:?}"
    );
    let (yaw, pitch) = (
        leg["heading_yaw_deg"].as_f64().unwrap().to_radians(),
        leg["heading_pitch_deg"].as_f64().unwrap().to_radians(),
    );
    let forward = [-last[2], -last[6], -last[10]];
    let want = [
        -yaw.sin() * pitch.cos(),
        pitch.sin(),
        -yaw.cos() * pitch.cos(),
    ];
    for (f, w) in forward.iter().zip(want) {
        assert!(
            (f - w).abs() < 1e-6,
            "forward {forward:?}, expected {want:?}"
        );
    }
    // The object the final view aims at is a real one: the nearest object of the simulator's scene.json stands
    // within 1 m of the estimated centre, and the aim height is not above its top.
    let object = &leg["leg"]["object"];
    let aim = object["aim_height_m"].as_f64().unwrap();
    let centre = loaded.map_to_world
        * nalgebra::Vector4::new(
            object["centre_m"][0].as_f64().unwrap(),
            0.0,
            object["centre_m"][1].as_f64().unwrap(),
            1.0,
        );
    let scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sim.join("scene.json")).unwrap()).unwrap();
    let (gap, top) = scene["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            let (lo, hi) = (&o["box_min_m"], &o["box_max_m"]);
            let f = |v: &serde_json::Value, i: usize| v[i].as_f64().unwrap();
            let dx = (f(lo, 0) - centre[0]).max(centre[0] - f(hi, 0)).max(0.0);
            let dz = (f(lo, 2) - centre[2]).max(centre[2] - f(hi, 2)).max(0.0);
            (dx.hypot(dz), f(hi, 1))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap();
    assert!(
        gap < 1.0,
        "no true object within 1 m of the estimate ({gap:.2} m)"
    );
    assert!(
        aim <= top + 0.05,
        "aim {aim:.2} m above the object's top {top:.2} m"
    );
    // A negative window is refused.
    lernr_refuses(
        &[
            "go",
            &s(&map),
            "bed",
            "--res",
            "16",
            "--heading-window=-5",
            "-o",
            &s(&tmp.path().join("go-bad")),
            "--weights",
            &s(&weights),
        ],
        "heading window",
    );

    // eval: same command, same table.
    let run_eval = |dir: &Path| {
        lernr(&[
            "eval",
            "--scenes",
            "1",
            "--seed",
            "3",
            "--frames",
            "30",
            "--assets",
            &a,
            "--weights",
            &s(&weights),
            "-o",
            &s(dir),
        ]);
        std::fs::read_to_string(dir.join("results.md")).unwrap()
    };
    let (e1, e2) = (
        run_eval(&tmp.path().join("e1")),
        run_eval(&tmp.path().join("e2")),
    );
    assert_eq!(e1, e2, "eval is deterministic");
    // The oracle (ground-truth instance ids splatted into the map) finds every class the walk saw.
    let results: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tmp.path().join("e1").join("results.json")).unwrap(),
    )
    .unwrap();
    let oracle: Vec<&serde_json::Value> = results["scenes"][0]["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["method"] == "oracle" && e["class_observed"] == true)
        .collect();
    assert!(!oracle.is_empty(), "{results}");
    for e in &oracle {
        assert_eq!(e["score"]["success"], true, "the oracle missed: {e}");
    }

    // eval --previews --preview-bound (a longer walk, which finds an object to preview): every preview carries
    // the bound (a share of the centre region; it is at least the path's own views by construction), and the
    // report counts the previews it would see, as the JSON has them.
    let bound_dir = tmp.path().join("e-bound");
    lernr(&[
        "eval",
        "--scenes",
        "1",
        "--seed",
        "2",
        "--frames",
        "60",
        "--assets",
        &a,
        "--weights",
        &s(&weights),
        "--previews",
        "--preview-bound",
        "-o",
        &s(&bound_dir),
    ]);
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(bound_dir.join("results.json")).unwrap())
            .unwrap();
    let previews = results["previews"].as_array().unwrap();
    // This walk finds one ObjectNav-class object (deterministic), so the checks below are not vacuous.
    assert!(!previews.is_empty(), "{results}");
    // Against the simulator's ground truth: no path point inside a wall or under furniture; and the path
    // ends within 1 m of its goal cell (the planner's own distance).
    for p in previews {
        assert_eq!(p["cells_in_obstacles"], 0, "{p}");
        assert!(p["end_to_goal_m"].as_f64().unwrap() < 1.0, "{p}");
    }
    let bounds: Vec<f64> = previews
        .iter()
        .map(|p| p["best_end_box_share"].as_f64().unwrap())
        .collect();
    let could = bounds.iter().filter(|&&b| b >= 0.5).count();
    let md = std::fs::read_to_string(bound_dir.join("results.md")).unwrap();
    assert!(
        md.contains(&format!(
            "of the goal cell, facing each object of the class) would see the target in {could} ("
        )),
        "{md}"
    );
    // The bound needs the previews.
    lernr_refuses(
        &[
            "eval",
            "--preview-bound",
            "-o",
            &s(&tmp.path().join("e-bad")),
        ],
        "--previews",
    );

    // ask, with the local LLM when fetched.
    if model_dir(
        "LERNR_LLM_DIR",
        "models/llm",
        "SmolLM2-135M-Instruct.Q4_1.gguf",
        "scripts/fetch-llm.sh",
    )
    .is_some()
    {
        let out = lernr(&["ask", &s(&map), "where can I sleep tonight?"]);
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("LLM answer"), "{text}");
        // JSON: the targets come most relevant to the request first; --llm-order searches the same targets.
        let map_arg = s(&map);
        let searched = |extra: &[&str]| -> Vec<(String, f64)> {
            let mut args = vec!["ask", &map_arg, "where can I take a bath?", "--json"];
            args.extend_from_slice(extra);
            let out = lernr(&args);
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            v["items"]
                .as_array()
                .unwrap()
                .iter()
                .map(|i| {
                    (
                        i["searched"].as_str().unwrap().to_string(),
                        i["relevance"].as_f64().unwrap(),
                    )
                })
                .collect()
        };
        let ranked = searched(&[]);
        assert!(!ranked.is_empty());
        // Wiring: the reported relevance is the MiniLM cosine of the target (prompted as the household model's
        // queries are) with the request, and the targets come in its order.
        let minilm = lernr::models::minilm::MiniLmTextTower::load(&minilm_dir).unwrap();
        let request = minilm.embed_texts(&["where can I take a bath?"]).unwrap();
        for (target, relevance) in &ranked {
            let prompt = lernr::models::household::query_prompt(target);
            let t = minilm.embed_texts(&[prompt.as_str()]).unwrap();
            let cosine: f32 = t[0].iter().zip(&request[0]).map(|(a, b)| a * b).sum();
            assert!(
                (cosine as f64 - relevance).abs() < 1e-4,
                "{target}: relevance {relevance}, cosine {cosine}"
            );
        }
        assert!(
            ranked.windows(2).all(|w| w[0].1 >= w[1].1),
            "not ordered by relevance: {ranked:?}"
        );
        let mut in_llm_order: Vec<String> = searched(&["--llm-order"])
            .into_iter()
            .map(|t| t.0)
            .collect();
        let mut by_relevance: Vec<String> = ranked.into_iter().map(|t| t.0).collect();
        in_llm_order.sort();
        by_relevance.sort();
        assert_eq!(in_llm_order, by_relevance);
        // --preview shows the way to the most relevant target found, as `go` does.
        let asked = tmp.path().join("ask");
        let out = lernr(&[
            "ask",
            &map_arg,
            "where can I take a bath?",
            "-o",
            &s(&asked),
            "--preview",
            "--res",
            "16",
            "--weights",
            &s(&weights),
        ]);
        let text = String::from_utf8_lossy(&out.stdout);
        let found = ranked_first_found(&text);
        for f in ["path.gif", "topdown.png", "saliency.png", "summary.json"] {
            let p = asked
                .join(format!("go-{}", found.replace(' ', "_")))
                .join(f);
            assert!(p.is_file(), "{} missing; output:\n{text}", p.display());
        }
    }

    // Another backend than the one that built the map is refused.
    let out = Command::new(env!("CARGO_BIN_EXE_lernr"))
        .args([
            "query",
            &s(&map),
            "bed",
            "--clip",
            &s(&shared.join("fixtures/clip-tiny")),
            "--tokenizer",
            &s(&shared.join("models/clip/tokenizer.json")),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("query with the model that built the map"),
        "{err}"
    );
}

/// The target `lernr ask --preview` previews: the one its "preview of the way to the …:" line names.
fn ranked_first_found(stdout: &str) -> String {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("preview of the way to the "))
        .and_then(|l| l.strip_suffix(':'))
        .unwrap_or_else(|| panic!("no preview line in:\n{stdout}"))
        .to_string()
}
