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
    if model_dir(
        "LERNR_MINILM",
        "models/minilm",
        "model.safetensors",
        "scripts/fetch-minilm.sh",
    )
    .is_none()
    {
        return;
    }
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

    // query: the recorded backend is found without flags.
    let out = lernr(&["query", &s(&map), "bed", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v.to_string().contains("candidates"), "{v}");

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
    assert!(leg["path_length_m"].as_f64().unwrap() >= 0.0);
    // The paper's full turn: 12 coarse headings + 2 per refinement level, then the pitch.
    assert_eq!(leg["headings_tried"].as_u64().unwrap(), 12 + 2 * 4);
    // Looking down at the object found near the goal (or level), never steeper than 60°.
    let pitch = leg["heading_pitch_deg"].as_f64().unwrap();
    assert!((-60.0..=0.0).contains(&pitch), "{pitch}");
    let aim = leg["leg"]["object"]["aim_height_m"].as_f64().unwrap();
    assert!((0.0..1.5).contains(&aim), "{aim}");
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
    assert!(e1.contains("oracle labels") && e1.contains("N = 5"), "{e1}");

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
    let bounds: Vec<f64> = previews
        .iter()
        .map(|p| p["best_end_box_share"].as_f64().unwrap())
        .collect();
    assert!(bounds.iter().all(|b| (0.0..=1.0).contains(b)), "{bounds:?}");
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
