//! Queries: formulas against hand-computed values, and a synthetic trajectory whose frames show distinct
//! pictures in distinct directions: querying each picture must return a place in its direction.

mod common;

use std::path::PathBuf;

use common::shared_dir;
use lernr::core::geometry::pose::{yaw_pose, Pose};
use lernr::core::geometry::{GridSpec, Intrinsics};
use lernr::core::trajectory::RgbdFrame;
use lernr::map::{FusionMode, HeightConfig, LatentMap, MapBuilder, VlChannels, VlMode};
use lernr::models::RnrModel;
use lernr::query::{candidates, score_cells, QueryConfig, ScoreMode, Searcher};
use lernr::vl::{ClipVl, PatchWeighting, VlIdentity};

fn tiny_vl_map(data: Vec<f32>, count: Vec<u32>, dim: usize, size: usize) -> LatentMap {
    let mut m = LatentMap::new(
        GridSpec::new(size, 0.25).unwrap(),
        32,
        Pose::identity(),
        HeightConfig::default(),
    )
    .unwrap();
    m.vl = Some(VlChannels {
        weight_sum: Vec::new(),
        mode: VlMode::Global,
        weighting: PatchWeighting::Uniform,
        identity: VlIdentity {
            backend: "test".into(),
            weights: PathBuf::from("none"),
            sha256: "0".into(),
            dim,
            config_sha256: None,
            bridge: None,
        },
        data,
        count,
    });
    m
}

#[test]
fn cell_scores_by_hand() {
    // 2 x 2 grid, D = 2, channel-major [D, S, S]; cell 3 unobserved.
    let cells = [[1.0f32, 0.0], [0.0, 1.0], [0.6, 0.8], [0.0, 0.0]];
    let mut data = vec![0f32; 2 * 4];
    for (c, v) in cells.iter().enumerate() {
        data[c] = v[0];
        data[4 + c] = v[1];
    }
    let map = tiny_vl_map(data, vec![1, 1, 1, 0], 2, 2);
    let vl = map.vl.as_ref().unwrap();
    let q = vec![1.0, 0.0];
    let negs = vec![vec![0.0, 1.0]];
    let joint = score_cells(vl, &q, &negs, ScoreMode::Joint, lernr::query::JOINT_SCALE).unwrap();
    // cell 0: sims (1, 0) → 1/(1+e^-100); cell 1: (0, 1) → e^-100/(1+e^-100); cell 2: (0.6, 0.8) → 1/(1+e^20)
    assert!((joint[0] - 1.0).abs() < 1e-6);
    assert!(joint[1] < 1e-30);
    assert!((joint[2] - 1.0 / (1.0 + 20f32.exp())).abs() < 1e-9);
    assert_eq!(joint[3], 0.0);
    let pair = score_cells(
        vl,
        &q,
        &negs,
        ScoreMode::Pairwise,
        lernr::query::JOINT_SCALE,
    )
    .unwrap();
    // cell 2: σ(10·(0.6 − 0.8)) = σ(−2)
    assert!((pair[2] - 1.0 / (1.0 + 2f32.exp())).abs() < 1e-6);
    assert!((pair[0] - 1.0 / (1.0 + (-10f32).exp())).abs() < 1e-6);
    assert!(
        score_cells(vl, &q, &[], ScoreMode::Joint, lernr::query::JOINT_SCALE).is_err(),
        "negatives are required"
    );
}

/// Cells that are not unit-norm (a mean of several frames' codes never is): the joint score takes the raw dot
/// product, as Le-RNR-Map does, while pairwise and cosine normalise the cell first.
#[test]
fn scores_of_cells_that_are_not_unit_norm() {
    // 2 x 2 grid, D = 2, channel-major: cell 0 = (0.3, 0.4) (norm 0.5), cell 1 = (3, 0) (norm 3), cells 2, 3
    // unobserved.
    let map = tiny_vl_map(
        vec![0.3, 3.0, 0.0, 0.0, 0.4, 0.0, 0.0, 0.0],
        vec![1, 1, 0, 0],
        2,
        2,
    );
    let vl = map.vl.as_ref().unwrap();
    let (q, negs) = (vec![1.0f32, 0.0], vec![vec![0.0f32, 1.0]]);
    let score = |mode| score_cells(vl, &q, &negs, mode, lernr::query::JOINT_SCALE).unwrap();
    // joint, raw: softmax(100 · [0.3, 0.4])₀ = 1 / (1 + e^10) (normalised it would be 1 / (1 + e^20))
    let joint = score(ScoreMode::Joint);
    assert!(
        (joint[0] - 1.0 / (1.0 + 10f32.exp())).abs() < 1e-9,
        "{}",
        joint[0]
    );
    assert!((joint[1] - 1.0).abs() < 1e-6);
    // pairwise on cosines (0.6, 0.8): σ(10 · (0.6 − 0.8)) = σ(−2) (raw it would be σ(−1))
    let pair = score(ScoreMode::Pairwise);
    assert!(
        (pair[0] - 1.0 / (1.0 + 2f32.exp())).abs() < 1e-6,
        "{}",
        pair[0]
    );
    assert!((pair[1] - 1.0 / (1.0 + (-10f32).exp())).abs() < 1e-6);
    // cosine: 0.3 / 0.5 and 3 / 3
    let cos = score(ScoreMode::Cosine);
    assert!(
        (cos[0] - 0.6).abs() < 1e-6 && (cos[1] - 1.0).abs() < 1e-6,
        "{cos:?}"
    );
    assert_eq!(
        (joint[2], pair[3], cos[2]),
        (0.0, 0.0, 0.0),
        "unobserved cells score 0"
    );
}

#[test]
fn candidates_suppress_a_radius_and_stop_at_the_threshold() {
    let s = 16;
    let map = tiny_vl_map(vec![0.0; s * s], vec![1; s * s], 1, s);
    let mut scores = vec![0.1f32; s * s];
    scores[2 * s + 2] = 0.9; // best
    scores[2 * s + 3] = 0.85; // within 1 m of the best: suppressed
    scores[12 * s + 12] = 0.7; // far: second candidate
    scores[12 * s + 2] = 0.5; // below the threshold
    let cfg = QueryConfig {
        suppress_radius_m: 1.0,
        threshold: 0.6,
        max_candidates: 5,
        ..QueryConfig::default()
    };
    let c = candidates(&map, &scores, &cfg, (0.0, 0.0));
    let cells: Vec<_> = c.iter().map(|g| g.cell).collect();
    assert_eq!(cells, vec![(2, 2), (12, 12)]);
    // cell (2, 2) of 16 at 0.25 m: centre ((2.5 - 8) · 0.25, …) = (-1.375, -1.375)
    assert_eq!(c[0].position_m, (-1.375, -1.375));
}

/// Cosine scores may all be negative: the best observed cell is still the answer, unobserved cells (score 0)
/// never are, and suppressed cells do not come back as 0.
#[test]
fn candidates_take_negative_cosines_and_skip_unobserved_cells() {
    let s = 16;
    let mut count = vec![1; s * s];
    count[5 * s + 5] = 0; // unobserved: its 0 must not win over negative scores
    let map = tiny_vl_map(vec![0.0; s * s], count, 1, s);
    let mut scores = vec![-0.5f32; s * s];
    scores[5 * s + 5] = 0.0;
    scores[2 * s + 2] = -0.1; // best observed
    scores[12 * s + 12] = -0.2; // second, far away
    let cfg = QueryConfig {
        suppress_radius_m: 1.0,
        threshold: f32::NEG_INFINITY,
        max_candidates: 2,
        ..QueryConfig::default()
    };
    let c = candidates(&map, &scores, &cfg, (0.0, 0.0));
    let cells: Vec<_> = c.iter().map(|g| g.cell).collect();
    assert_eq!(cells, vec![(2, 2), (12, 12)]);
    assert!((c[0].score + 0.1).abs() < 1e-6);
}

/// Four frames from the origin facing yaw 0°, 90°, 180°, 270°, each showing one photograph on a wall 3 m away.
fn synthetic_frames(shared: &std::path::Path) -> Vec<(RgbdFrame, Pose, PathBuf)> {
    let names = ["coffee.png", "chelsea.png", "astronaut.png", "rocket.jpg"];
    names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let path = shared.join("fixtures/images").join(name);
            let img = image::open(&path).unwrap().to_rgb8();
            let img =
                image::imageops::resize(&img, 128, 128, image::imageops::FilterType::Triangle);
            let n = 128 * 128;
            let mut rgb = vec![0f32; 3 * n];
            for (p, px) in img.pixels().enumerate() {
                for c in 0..3 {
                    rgb[c * n + p] = px[c] as f32 / 255.0;
                }
            }
            let frame = RgbdFrame {
                width: 128,
                height: 128,
                rgb,
                depth_m: vec![3.0; n],
            };
            (
                frame,
                yaw_pose(0.0, 0.0, 0.0, (i as f64) * std::f64::consts::FRAC_PI_2),
                path,
            )
        })
        .collect()
}

#[test]
fn pictures_are_found_where_they_were_seen() {
    let Some(shared) = shared_dir() else { return };
    let rnr = RnrModel::load(shared.join("models/rnr/autoenc_large.ckpt")).unwrap();
    let clip = ClipVl::load(
        &shared.join("fixtures/clip-tiny"),
        Some(&shared.join("models/clip/tokenizer.json")),
        None,
    )
    .unwrap();
    let frames = synthetic_frames(&shared);
    {
        let mode = VlMode::Global;
        let mut b = MapBuilder::new(
            &rnr,
            Intrinsics::square_90deg(128),
            &frames[0].1,
            GridSpec::default(),
            HeightConfig::default(),
            FusionMode::Mean,
        )
        .unwrap()
        .with_vision_language(&clip, mode)
        .unwrap();
        let batch: Vec<_> = frames.iter().map(|(f, p, _)| (f.clone(), *p)).collect();
        b.add_frames(&batch).unwrap();
        let map = b.finish();
        {
            let score = ScoreMode::Cosine;
            let searcher = Searcher::new(&clip, QueryConfig::default()).unwrap();
            for (i, (_, _, path)) in frames.iter().enumerate() {
                let img = image::open(path).unwrap().to_rgb8();
                let r = searcher
                    .search_image(&map, "picture", &img, (0.0, 0.0))
                    .unwrap();
                let g = r.goal().unwrap();
                let (x, z) = g.position_m;
                // yaw θ looks along (-sin θ, -cos θ)
                let yaw = (i as f64) * std::f64::consts::FRAC_PI_2;
                let along = -x * yaw.sin() - z * yaw.cos();
                let dist = (x * x + z * z).sqrt();
                eprintln!("{mode:?}/{score:?}: {} found at ({x:.2}, {z:.2}) m, along its view {along:.2} m", path.display());
                assert!(
                    along > 0.7 * dist && (2.0..4.8).contains(&dist),
                    "{mode:?}/{score:?}: {} at ({x}, {z})",
                    path.display()
                );
            }
        }
        // errors: empty query, map without VL channels, a different model
        let searcher = Searcher::new(&clip, QueryConfig::default()).unwrap();
        assert!(searcher.search_text(&map, "  ", (0.0, 0.0)).is_err());
        let mut plain = map.clone();
        plain.vl = None;
        let e = searcher
            .search_text(&plain, "couch", (0.0, 0.0))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no vision-language channels"), "{e}");
        let mut other = map.clone();
        other.vl.as_mut().unwrap().identity.sha256 = "feedbeef".into();
        let e = searcher
            .search_text(&other, "couch", (0.0, 0.0))
            .unwrap_err()
            .to_string();
        assert!(e.contains("query with the model that built the map"), "{e}");
        // the text path and multi-object search run end to end
        let seq = searcher
            .search_sequence(&map, "chair, couch", (0.0, 0.0))
            .unwrap();
        assert_eq!(seq.len(), 2);
        assert_eq!(seq[1].from_m, seq[0].goal().unwrap().position_m);
    }
}

/// A deterministic stand-in model for the dense path: embeddings are (r, g, b, 0.2) of the mean colour of the
/// image / of each 16 × 16 patch, normalised. It lets the test check the dense splatting geometry exactly.
struct ColourVl {
    identity: VlIdentity,
    /// Confidence-weighted fusion: patches more red than blue weigh 0.25, the others 0.75.
    weighted: bool,
}

fn colour_vl(weighted: bool) -> ColourVl {
    ColourVl {
        identity: VlIdentity {
            backend: "colour".into(),
            weights: PathBuf::from("none"),
            sha256: "c".into(),
            dim: 4,
            config_sha256: None,
            bridge: None,
        },
        weighted,
    }
}

/// A map with dense codes from `vl` of `frames` (at their poses) in one batch.
fn dense_map(rnr: &RnrModel, vl: &ColourVl, frames: &[(RgbdFrame, Pose)]) -> LatentMap {
    let mut b = MapBuilder::new(
        rnr,
        Intrinsics::square_90deg(128),
        &Pose::identity(),
        GridSpec::default(),
        HeightConfig::default(),
        FusionMode::Mean,
    )
    .unwrap()
    .with_vision_language(vl, VlMode::Dense)
    .unwrap();
    b.add_frames(frames).unwrap();
    b.finish()
}

fn colour_embedding(r: f32, g: f32, b: f32) -> Vec<f32> {
    let v = [r, g, b, 0.2];
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.iter().map(|x| x / n).collect()
}

impl lernr::vl::VisionLanguage for ColourVl {
    fn dim(&self) -> usize {
        4
    }
    fn identity(&self) -> &VlIdentity {
        &self.identity
    }
    fn embed_frames(&self, frames: &[&[f32]], h: usize, w: usize) -> lernr::Result<Vec<Vec<f32>>> {
        let n = h * w;
        Ok(frames
            .iter()
            .map(|f| {
                let m = |c: usize| f[c * n..(c + 1) * n].iter().sum::<f32>() / n as f32;
                colour_embedding(m(0), m(1), m(2))
            })
            .collect())
    }
    fn embed_images(&self, images: &[image::RgbImage]) -> lernr::Result<Vec<Vec<f32>>> {
        Ok(images
            .iter()
            .map(|image| {
                let n = (image.width() * image.height()) as f32;
                let m = |c: usize| image.pixels().map(|p| p[c] as f32 / 255.0).sum::<f32>() / n;
                colour_embedding(m(0), m(1), m(2))
            })
            .collect())
    }
    fn embed_texts(&self, texts: &[&str]) -> lernr::Result<Vec<Vec<f32>>> {
        Ok(texts
            .iter()
            .map(|_| colour_embedding(0.3, 0.3, 0.3))
            .collect())
    }
    fn dense_frames(
        &self,
        frames: &[&[f32]],
        h: usize,
        w: usize,
    ) -> lernr::Result<Vec<lernr::vl::DenseFeatures>> {
        let (gh, gw) = (h / 16, w / 16);
        Ok(frames
            .iter()
            .map(|f| {
                let mut data = Vec::with_capacity(gh * gw * 4);
                for py in 0..gh {
                    for px in 0..gw {
                        let mut m = [0f32; 3];
                        for y in py * 16..(py + 1) * 16 {
                            for x in px * 16..(px + 1) * 16 {
                                for (c, mc) in m.iter_mut().enumerate() {
                                    *mc += f[c * h * w + y * w + x] / 256.0;
                                }
                            }
                        }
                        data.extend(colour_embedding(m[0], m[1], m[2]));
                    }
                }
                lernr::vl::DenseFeatures {
                    grid_h: gh,
                    grid_w: gw,
                    dim: 4,
                    data,
                }
            })
            .collect())
    }
    fn patch_weighting(&self) -> PatchWeighting {
        if self.weighted {
            PatchWeighting::Confidence
        } else {
            PatchWeighting::Uniform
        }
    }
    fn patch_confidences(&self, dense: &lernr::vl::DenseFeatures) -> lernr::Result<Vec<f32>> {
        Ok(dense
            .data
            .chunks_exact(4)
            .map(|e| if e[0] > e[2] { 0.25 } else { 0.75 })
            .collect())
    }
}

#[test]
fn confidence_weighted_cells_are_the_weighted_mean_of_their_patches() {
    let Some(shared) = shared_dir() else { return };
    let rnr = RnrModel::load(shared.join("models/rnr/autoenc_large.ckpt")).unwrap();
    // The same view twice, a wall 3 m away: once all red (weight 0.25), once all blue (0.75).
    let n = 128 * 128;
    let frame = |c: usize| {
        let mut rgb = vec![0f32; 3 * n];
        rgb[c * n..(c + 1) * n].fill(1.0);
        RgbdFrame {
            width: 128,
            height: 128,
            rgb,
            depth_m: vec![3.0; n],
        }
    };
    let (red, blue) = (
        colour_embedding(1.0, 0.0, 0.0),
        colour_embedding(0.0, 0.0, 1.0),
    );
    for (weighted, w_red) in [(false, 0.5), (true, 0.25)] {
        let map = dense_map(
            &rnr,
            &colour_vl(weighted),
            &[(frame(0), Pose::identity()), (frame(2), Pose::identity())],
        );
        let channels = map.vl.as_ref().unwrap();
        let want = if weighted {
            PatchWeighting::Confidence
        } else {
            PatchWeighting::Uniform
        };
        assert_eq!(channels.weighting, want);
        let cells = channels.count.len();
        let observed: Vec<usize> = (0..cells).filter(|&c| channels.count[c] > 0).collect();
        assert!(observed.len() > 10, "{} cells observed", observed.len());
        for &c in &observed {
            for ch in 0..4 {
                let expected = w_red * red[ch] + (1.0 - w_red) * blue[ch];
                let got = channels.data[ch * cells + c];
                assert!(
                    (got - expected).abs() < 1e-5,
                    "{weighted}: cell {c} channel {ch}: {got} against {expected}"
                );
            }
        }
    }
}

#[test]
fn dense_features_land_where_they_were_seen() {
    let Some(shared) = shared_dir() else { return };
    let rnr = RnrModel::load(shared.join("models/rnr/autoenc_large.ckpt")).unwrap();
    let vl = colour_vl(false);
    // One frame facing -z whose left half is red and right half blue, a wall 3 m away.
    let n = 128 * 128;
    let mut rgb = vec![0f32; 3 * n];
    for y in 0..128 {
        for x in 0..128 {
            let c = if x < 64 { 0 } else { 2 };
            rgb[c * n + y * 128 + x] = 1.0;
        }
    }
    let frame = RgbdFrame {
        width: 128,
        height: 128,
        rgb,
        depth_m: vec![3.0; n],
    };
    let map = dense_map(&rnr, &vl, &[(frame, Pose::identity())]);
    let searcher = Searcher::new(&vl, QueryConfig::default()).unwrap();
    for (colour, want_left) in [([255u8, 0, 0], true), ([0, 0, 255], false)] {
        let img = image::RgbImage::from_pixel(8, 8, image::Rgb(colour));
        let g = searcher
            .search_image(&map, "colour", &img, (0.0, 0.0))
            .unwrap()
            .goal()
            .unwrap()
            .clone();
        let (x, z) = g.position_m;
        eprintln!("{colour:?} found at ({x:.2}, {z:.2}) m");
        assert!((-3.3..-2.6).contains(&z), "on the wall: z = {z}");
        assert_eq!(x < 0.0, want_left, "{colour:?} at x = {x}");
        assert!(g.score > 0.95);
    }
}

#[test]
fn same_weights_with_another_config_are_refused() {
    // A map built by "colour" weights "c" under config "aaa"; the query model has the same weights.
    let mut map = tiny_vl_map(vec![0.5; 4 * 4], vec![1; 4], 4, 2);
    let identity = |config: Option<&str>| VlIdentity {
        backend: "colour".into(),
        weights: PathBuf::from("none"),
        sha256: "c".into(),
        dim: 4,
        config_sha256: config.map(String::from),
        bridge: None,
    };
    map.vl.as_mut().unwrap().identity = identity(Some("aaa"));
    let query = colour_embedding(1.0, 0.0, 0.0);
    let search = |vl: &ColourVl, map: &LatentMap| {
        Searcher::new(vl, QueryConfig::default())
            .unwrap()
            .search_embedding(map, "red", &query, ScoreMode::Joint, (0.0, 0.0))
            .map(|_| ())
    };
    let other = ColourVl {
        identity: identity(Some("bbb")),
        weighted: false,
    };
    let e = search(&other, &map).unwrap_err().to_string();
    assert!(e.contains("another architecture config"), "{e}");
    // The same config, or a map from before configs were recorded: accepted.
    let same = ColourVl {
        identity: identity(Some("aaa")),
        weighted: false,
    };
    assert!(search(&same, &map).is_ok());
    map.vl.as_mut().unwrap().identity = identity(None);
    assert!(search(&other, &map).is_ok());
}
