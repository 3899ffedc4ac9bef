//! End to end against the original code: the shared fixture's frames written as a `lernr-trajectory/1` folder
//! (float32 `.npy`, so nothing is quantised), `lernr build --fusion rnr-compat`, and the map file compared with
//! the fixture's `map_after_t` / `count_after_t` computed by RNR-Map's own `embed_obs`, for both models.
//! Unlike `rnr_parity.rs` (which splats the fixture's latents), this runs lernr's whole input path: frame
//! decoding, depth normalisation and resizing, the encoder, the splat and the map frame.

mod common;

use std::path::Path;

use common::{lernr, max_abs_diff, shared_dir, Fixture};
use lernr::core::trajectory::Trajectory;
use lernr::map::load_map;

/// Frames `0..frames` of a fixture as a lossless trajectory folder, checked to load back exactly.
fn write_fixture_frames(fx: &Fixture, res: usize, frames: usize, dir: &Path) {
    common::write_fixture_trajectory(fx, res, frames, dir, true);
    let n = res * res;
    let traj = Trajectory::open(dir).unwrap();
    let first = traj.load_frame(0).unwrap();
    assert_eq!(first.rgb, fx.get("rgb")[..3 * n], "RGB .npy round trip");
    assert_eq!(
        first.depth_m,
        fx.get("depth")[..n]
            .iter()
            .map(|d| d * 10.0)
            .collect::<Vec<_>>(),
        "depth .npy round trip"
    );
}

fn check_model(name: &str, res: usize) {
    let Some(shared) = shared_dir() else { return };
    let fx = Fixture::load(&shared.join(format!("fixtures/rnr/{name}.safetensors")));
    let weights = shared.join(format!("models/rnr/autoenc_{name}.ckpt"));
    let tmp = tempfile::tempdir().unwrap();
    // The fixture fuses frames 0, 1, 2 one at a time: a build of the first t + 1 frames is its map after t.
    for t in 0..3 {
        let traj = tmp.path().join(format!("traj-{t}"));
        write_fixture_frames(&fx, res, t + 1, &traj);
        let map_path = tmp.path().join(format!("map-{t}.safetensors"));
        lernr(&[
            "build",
            traj.to_str().unwrap(),
            "-o",
            map_path.to_str().unwrap(),
            "--weights",
            weights.to_str().unwrap(),
            "--no-vl",
            "--fusion",
            "rnr-compat",
        ]);
        let map = load_map(&map_path).unwrap();
        let want_count = fx.get(&format!("count_after_{t}"));
        let count: Vec<f32> = map.rnr_count.iter().map(|&c| c as f32).collect();
        let differing = count.iter().zip(want_count).filter(|(a, b)| a != b).count();
        let d_map = max_abs_diff(&map.rnr, fx.get(&format!("map_after_{t}")));
        eprintln!(
            "{name}: lernr build of frames 0..={t}: map max|diff| = {d_map:.3e}, count cells differing = {differing}, observed cells = {}",
            map.observed_cells()
        );
        assert!(map.observed_cells() > 100, "the frames cover the map");
        assert_eq!(differing, 0, "{name}: count map after frame {t} differs");
        assert!(
            d_map <= 1e-4,
            "{name}: map after frame {t} differs by {d_map}"
        );
    }
}

#[test]
fn lernr_build_matches_the_original_code_large() {
    check_model("large", 128);
}

#[test]
fn lernr_build_matches_the_original_code_small() {
    check_model("small", 64);
}
