//! Argument checks of the CLI, each run against otherwise valid inputs (a real map, the shared weights, the tiny
//! asset set) so that a refusal can only come from the argument named; and `lernr convert` end to end.

mod common;

use std::path::{Path, PathBuf};

use common::{lernr, lernr_refuses, shared_dir, Fixture};
use lernr::map::load_map;
use lernr::models::rnr::checkpoint::load_tensors;
use lernr::models::RnrModel;

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// The shared inputs: RNR weights, the tiny CLIP model and its tokenizer.
struct Inputs {
    shared: PathBuf,
    weights: String,
    clip: String,
    tokenizer: String,
}

fn inputs() -> Option<Inputs> {
    let shared = shared_dir()?;
    Some(Inputs {
        weights: s(&shared.join("models/rnr/autoenc_large.ckpt")),
        clip: s(&shared.join("fixtures/clip-tiny")),
        tokenizer: s(&shared.join("models/clip/tokenizer.json")),
        shared,
    })
}

/// Writes the large fixture's four 128² frames as a (PNG) trajectory folder.
fn write_fixture_trajectory(shared: &Path, dir: &Path) {
    let fx = Fixture::load(&shared.join("fixtures/rnr/large.safetensors"));
    common::write_fixture_trajectory(&fx, 128, 4, dir, false);
}

/// Builds a queryable map (CLIP-tiny, global codes) of the fixture trajectory under `dir`.
fn clip_map(inp: &Inputs, dir: &Path) -> String {
    let traj = dir.join("traj");
    write_fixture_trajectory(&inp.shared, &traj);
    let map = dir.join("map.safetensors");
    lernr(&[
        "build",
        &s(&traj),
        "-o",
        &s(&map),
        "--weights",
        &inp.weights,
        "--clip",
        &inp.clip,
        "--tokenizer",
        &inp.tokenizer,
        "--vl-mode",
        "global",
    ]);
    s(&map)
}

/// `build --batch 0` is refused by name, writing no map; the same command with `--batch 2` builds it.
#[test]
fn build_refuses_a_zero_batch() {
    let Some(inp) = inputs() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let traj = tmp.path().join("traj");
    write_fixture_trajectory(&inp.shared, &traj);
    let map = tmp.path().join("map.safetensors");
    let args = |batch: &'static str| {
        vec![
            "build".to_string(),
            s(&traj),
            "-o".into(),
            s(&map),
            "--weights".into(),
            inp.weights.clone(),
            "--no-vl".into(),
            "--batch".into(),
            batch.into(),
        ]
    };
    let zero = args("0");
    lernr_refuses(
        &zero.iter().map(String::as_str).collect::<Vec<_>>(),
        "--batch must be at least 1",
    );
    assert!(!map.exists(), "a refused build wrote {}", map.display());
    let two = args("2");
    lernr(&two.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(load_map(&map).unwrap().frame_poses.len(), 4);
}

/// `query MAP` with neither words nor `--image` asks for one, on a map that answers `query MAP couch`.
#[test]
fn query_needs_words_or_an_image() {
    let Some(inp) = inputs() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let map = clip_map(&inp, tmp.path());
    lernr_refuses(
        &["query", &map, "--tokenizer", &inp.tokenizer],
        "give a query (words) or --image PICTURE",
    );
    lernr(&["query", &map, "couch", "--tokenizer", &inp.tokenizer]);
}

/// The empty query (`""`, or only commas and blanks) is refused as empty, on a map that can be queried.
#[test]
fn query_refuses_an_empty_query() {
    let Some(inp) = inputs() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let map = clip_map(&inp, tmp.path());
    for empty in ["", " , ,"] {
        lernr_refuses(
            &["query", &map, empty, "--tokenizer", &inp.tokenizer],
            "the query is empty",
        );
    }
    lernr(&["query", &map, "couch", "--tokenizer", &inp.tokenizer]);
}

/// With no negative prompts (`--negatives ""` or `","`) the joint and pairwise scores, which are relative to
/// negatives, are refused, not silently given the defaults; one negative is enough.
#[test]
fn query_refuses_scores_without_negatives() {
    let Some(inp) = inputs() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let map = clip_map(&inp, tmp.path());
    for score in ["joint", "pairwise"] {
        for negatives in ["", ","] {
            lernr_refuses(
                &[
                    "query",
                    &map,
                    "couch",
                    "--tokenizer",
                    &inp.tokenizer,
                    "--score",
                    score,
                    "--negatives",
                    negatives,
                ],
                "at least one negative prompt is needed",
            );
        }
        lernr(&[
            "query",
            &map,
            "couch",
            "--tokenizer",
            &inp.tokenizer,
            "--score",
            score,
            "--negatives",
            "floor",
        ]);
    }
}

/// `go --candidates 2` with two items ("chair, couch") is refused before anything is planned or written.
#[test]
fn go_refuses_candidates_for_several_items() {
    let Some(inp) = inputs() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let map = clip_map(&inp, tmp.path());
    let out = tmp.path().join("go");
    lernr_refuses(
        &[
            "go",
            &map,
            "chair, couch",
            "--candidates",
            "2",
            "--tokenizer",
            &inp.tokenizer,
            "--weights",
            &inp.weights,
            "--res",
            "16",
            "-o",
            &s(&out),
        ],
        "--candidates applies to a single item; \"chair, couch\" has 2",
    );
    assert!(!out.exists(), "a refused go created {}", out.display());
}

/// `ask --preview` without `-o` is refused by the argument parser, naming `--output`.
#[test]
fn ask_preview_needs_an_output_folder() {
    let Some(inp) = inputs() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let map = clip_map(&inp, tmp.path());
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lernr"))
        .args([
            "ask",
            &map,
            "where can I sit?",
            "--preview",
            "--tokenizer",
            &inp.tokenizer,
            "--weights",
            &inp.weights,
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "ask --preview without -o succeeded");
    assert!(
        err.contains("required arguments were not provided") && err.contains("--output"),
        "{err}"
    );
}

/// `eval --scenes 0` and `eval --frames 0` are refused by name (with valid assets, weights and model), and
/// write no output folder.
#[test]
fn eval_refuses_zero_scenes_or_frames() {
    let Some(inp) = inputs() else { return };
    let assets = tempfile::tempdir().unwrap();
    common::tiny_assets::write_tiny_assets(assets.path());
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("eval");
    for (scenes, frames) in [("0", "8"), ("1", "0")] {
        lernr_refuses(
            &[
                "eval",
                "--scenes",
                scenes,
                "--frames",
                frames,
                "--assets",
                &s(assets.path()),
                "--weights",
                &inp.weights,
                "--clip",
                &inp.clip,
                "--tokenizer",
                &inp.tokenizer,
                "-o",
                &s(&out),
            ],
            "--scenes and --frames must be at least 1",
        );
        assert!(!out.exists(), "a refused eval created {}", out.display());
    }
}

/// `eval --negatives ""` is refused (the no-negatives variant is evaluated anyway), writing nothing.
#[test]
fn eval_refuses_empty_negatives() {
    let Some(inp) = inputs() else { return };
    let assets = tempfile::tempdir().unwrap();
    common::tiny_assets::write_tiny_assets(assets.path());
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("eval");
    lernr_refuses(
        &[
            "eval",
            "--scenes",
            "1",
            "--frames",
            "8",
            "--negatives",
            "",
            "--assets",
            &s(assets.path()),
            "--weights",
            &inp.weights,
            "--clip",
            &inp.clip,
            "--tokenizer",
            &inp.tokenizer,
            "-o",
            &s(&out),
        ],
        "give at least one negative prompt",
    );
    assert!(!out.exists(), "a refused eval created {}", out.display());
}

/// The f32 values of a tensor, for bit-exact comparison.
fn f32_bits(t: &candle_core::Tensor) -> Vec<u32> {
    t.to_dtype(candle_core::DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()
        .iter()
        .map(|v| v.to_bits())
        .collect()
}

/// `lernr convert` of the large RNR checkpoint: the safetensors file has the same tensors (names, shapes,
/// f32 bits), the same tensor fingerprint, loads as an RNR model, and a map built and a view rendered with
/// it are bit-identical to those of the checkpoint.
#[test]
fn convert_gives_bit_identical_weights() {
    let Some(inp) = inputs() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let converted = tmp.path().join("autoenc_large.safetensors");
    let out = lernr(&["convert", &inp.weights, "-o", &s(&converted)]);
    let (want, want_info) = load_tensors(Path::new(&inp.weights)).unwrap();
    let (got, got_info) = load_tensors(&converted).unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(&format!("wrote {} tensors to", want.len())),
        "{stdout}"
    );
    let mut names: Vec<_> = want.keys().collect();
    names.sort();
    let mut got_names: Vec<_> = got.keys().collect();
    got_names.sort();
    assert_eq!(got_names, names, "tensor names differ");
    for name in names {
        assert_eq!(got[name].dims(), want[name].dims(), "{name}: shape");
        assert_eq!(got[name].dtype(), candle_core::DType::F32, "{name}: dtype");
        assert!(
            f32_bits(&got[name]) == f32_bits(&want[name]),
            "{name}: values differ"
        );
    }
    assert_eq!(got_info.tensors_sha256, want_info.tensors_sha256);
    RnrModel::load(&converted).expect("converted weights load");

    // Build (encoder) and render (decoder) with each file.
    let traj = tmp.path().join("traj");
    write_fixture_trajectory(&inp.shared, &traj);
    let run = |weights: &str, tag: &str| {
        let map = tmp.path().join(format!("map-{tag}.safetensors"));
        lernr(&[
            "build",
            &s(&traj),
            "-o",
            &s(&map),
            "--weights",
            weights,
            "--no-vl",
        ]);
        let png = tmp.path().join(format!("view-{tag}.png"));
        let raw = tmp.path().join(format!("view-{tag}.safetensors"));
        lernr(&[
            "render",
            &s(&map),
            "--pose",
            "0,0,0",
            "-o",
            &s(&png),
            "--raw",
            &s(&raw),
            "--res",
            "16",
            "--weights",
            weights,
        ]);
        (load_map(&map).unwrap(), std::fs::read(&raw).unwrap())
    };
    let (map_ckpt, view_ckpt) = run(&inp.weights, "ckpt");
    let (map_conv, view_conv) = run(&s(&converted), "conv");
    assert!(
        map_conv.observed_cells() > 200,
        "the fixture covers the map"
    );
    assert!(map_conv.rnr == map_ckpt.rnr, "map codes differ");
    assert_eq!(map_conv.rnr_count, map_ckpt.rnr_count);
    assert_eq!(map_conv.heights, map_ckpt.heights);
    let (a, b) = (
        map_conv.rnr_weights.as_ref().unwrap(),
        map_ckpt.rnr_weights.as_ref().unwrap(),
    );
    assert_eq!(
        a.tensors_sha256, b.tensors_sha256,
        "maps record the same tensors"
    );
    assert!(view_conv == view_ckpt, "rendered views differ");
}

/// `lernr convert` of a missing file or of a file that is no checkpoint fails naming the file and the
/// problem, and writes no output.
#[test]
fn convert_reports_bad_input() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.safetensors");
    let missing = tmp.path().join("missing-weights.ckpt");
    lernr_refuses(
        &["convert", &s(&missing), "-o", &s(&out)],
        &format!("weights {}: file not found", missing.display()),
    );
    let junk = tmp.path().join("notes-not-a.ckpt");
    std::fs::write(&junk, "these are notes, not a PyTorch checkpoint\n").unwrap();
    lernr_refuses(
        &["convert", &s(&junk), "-o", &s(&out)],
        &format!(
            "weights {}: cannot read as a PyTorch checkpoint",
            junk.display()
        ),
    );
    assert!(!out.exists(), "a failed convert wrote {}", out.display());
}
