//! Parity of the RNR-Map port with the fixtures computed by the original PyTorch code
//! (`../shared/fixtures/rnr/{large,small}.safetensors`).

mod common;

use candle_core::{Device, Tensor};
use common::{max_abs_diff, shared_dir, Fixture};
use lernr::core::geometry::pose::{rigid_inverse, Pose};
use lernr::core::geometry::{GridSpec, Intrinsics};
use lernr::core::image::resize_depth;
use lernr::map::render::render_view;
use lernr::map::{FusionMode, HeightConfig, LatentMap};
use lernr::models::RnrModel;

struct Case {
    model: RnrModel,
    fx: Fixture,
}

fn case(name: &str) -> Option<Case> {
    let shared = shared_dir()?;
    let model = RnrModel::load(shared.join(format!("models/rnr/autoenc_{name}.ckpt")))
        .expect("load checkpoint");
    let fx = Fixture::load(&shared.join(format!("fixtures/rnr/{name}.safetensors")));
    Some(Case { model, fx })
}

/// `[4, 4, R, R]` encoder input of the fixture frames: RGB and normalised depth.
fn encoder_input(fx: &Fixture) -> Tensor {
    let rgb = Tensor::from_slice(fx.get("rgb"), fx.shape("rgb"), &Device::Cpu).unwrap();
    let depth = Tensor::from_slice(fx.get("depth"), fx.shape("depth"), &Device::Cpu).unwrap();
    Tensor::cat(&[rgb, depth], 1).unwrap()
}

fn check_encoder(c: &Case) {
    let x = encoder_input(&c.fx);
    let raw = c
        .model
        .encoder
        .forward(&x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let want_raw = c.fx.get("encoder_raw");
    // The raw output reaches |x| ~ 460: compare it relative to its scale (f32 sums of 576 products).
    let scale = want_raw.iter().fold(0f32, |m, v| m.max(v.abs()));
    let d_raw = max_abs_diff(&raw, want_raw) / scale;
    let lat = c
        .model
        .encoder
        .encode(&x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let d_lat = max_abs_diff(&lat, c.fx.get("latents"));
    eprintln!("encoder_raw max|diff|/max|raw| = {d_raw:.3e}, latents max|diff| = {d_lat:.3e}");
    assert!(d_raw <= 1e-4 && d_lat <= 1e-4);
}

/// Fuses the fixture's frames 0..3 one at a time, as RNR-Map's demos do.
fn fuse_fixture(c: &Case, fusion: FusionMode, mut after_frame: impl FnMut(usize, &LatentMap)) {
    let cfg = &c.model.config;
    let (img, lr) = (cfg.img_res, cfg.latent_res());
    let latents = c.fx.get("latents");
    let depth = c.fx.get("depth");
    let per = cfg.latent_dim * lr * lr;
    let mut map = LatentMap::new(
        GridSpec::default(),
        cfg.latent_dim,
        Pose::identity(),
        HeightConfig::default(),
    )
    .unwrap();
    map.fusion = fusion;
    let intr = Intrinsics::square_90deg(img as u32).scaled_to(lr as u32, lr as u32);
    for t in 0..3 {
        let camera_to_map = rigid_inverse(&c.fx.matrix("Rt", t));
        let depth_m: Vec<f32> = depth[t * img * img..(t + 1) * img * img]
            .iter()
            .map(|d| d * 10.0)
            .collect();
        let d_lat = resize_depth(&depth_m, img, img, lr, lr);
        map.splat_latents(
            &latents[t * per..(t + 1) * per],
            &d_lat,
            &intr,
            &camera_to_map,
        )
        .unwrap();
        after_frame(t, &map);
    }
}

/// RNR-compatible fusion reproduces the original's maps and count maps exactly.
fn check_fusion(c: &Case) {
    fuse_fixture(c, FusionMode::RnrCompat, |t, map| {
        let want_count = c.fx.get(&format!("count_after_{t}"));
        let count: Vec<f32> = map.rnr_count.iter().map(|&v| v as f32).collect();
        let mismatched = count.iter().zip(want_count).filter(|(a, b)| a != b).count();
        let d_map = max_abs_diff(&map.rnr, c.fx.get(&format!("map_after_{t}")));
        eprintln!(
            "after frame {t}: map max|diff| = {d_map:.3e}, count cells differing = {mismatched}"
        );
        assert_eq!(mismatched, 0, "count map after frame {t} differs");
        assert!(d_map <= 1e-4, "map after frame {t} differs by {d_map}");
    });
}

/// lernr's default fusion is the exact mean: it equals the original wherever the original's pseudo-count
/// did not interfere, and elsewhere the original is ours damped by exactly n / (n + 1).
fn check_mean_fusion(c: &Case) {
    let cells = 128 * 128;
    fuse_fixture(c, FusionMode::Mean, |t, map| {
        let want = c.fx.get(&format!("map_after_{t}"));
        let want_count = c.fx.get(&format!("count_after_{t}"));
        let (mut exact, mut damped) = (0, 0);
        for cell in 0..cells {
            let n = map.rnr_count[cell] as f32;
            let rnr_n = want_count[cell];
            let factor = if n == 0.0 {
                assert!(
                    rnr_n == 1.0 || t == 0 && rnr_n == 0.0,
                    "cell {cell}: unobserved here, count {rnr_n} there"
                );
                continue;
            } else if rnr_n == n {
                exact += 1;
                1.0
            } else {
                assert_eq!(rnr_n, n + 1.0, "cell {cell} after frame {t}");
                damped += 1;
                n / (n + 1.0)
            };
            for ch in 0..32 {
                let (ours, theirs) = (map.rnr[ch * cells + cell], want[ch * cells + cell]);
                assert!(
                    (ours * factor - theirs).abs() <= 1e-4,
                    "cell {cell} channel {ch}: {ours} vs {theirs}"
                );
            }
        }
        eprintln!("mean fusion after frame {t}: {exact} cells equal to RNR, {damped} cells damped there by n/(n+1)");
    });
}

fn check_mlp_probe(c: &Case) {
    let z = c.fx.get("mlp_z");
    let coords: Vec<[f32; 3]> =
        c.fx.get("mlp_coords")
            .chunks(3)
            .map(|v| [v[0], v[1], v[2]])
            .collect();
    let dirs: Vec<[f32; 3]> =
        c.fx.get("mlp_dirs")
            .chunks(3)
            .map(|v| [v[0], v[1], v[2]])
            .collect();
    let (feat, alpha) = c.model.mlp.forward(z, &coords, &dirs);
    let d_feat = max_abs_diff(&feat, c.fx.get("mlp_feat"));
    let d_alpha = max_abs_diff(&alpha, c.fx.get("mlp_alpha"));
    eprintln!("mlp feat max|diff| = {d_feat:.3e}, alpha max|diff| = {d_alpha:.3e}");
    assert!(d_feat <= 1e-4 && d_alpha <= 1e-4);
}

/// The fixture's map after its two frames (the renders' input).
fn fixture_map(c: &Case) -> LatentMap {
    let mut map = LatentMap::new(
        GridSpec::default(),
        c.model.config.latent_dim,
        Pose::identity(),
        HeightConfig::default(),
    )
    .unwrap();
    map.rnr = c.fx.get("map_after_2").to_vec();
    map
}

fn check_render(c: &Case) {
    let cfg = &c.model.config;
    let map = fixture_map(c);
    for which in ["seen", "novel"] {
        let camera_to_map = rigid_inverse(&c.fx.matrix(&format!("render_pose_{which}"), 0));
        let view = render_view(&c.model, &map, &camera_to_map, cfg.nerf_res).unwrap();
        let d_rgb = max_abs_diff(&view.rgb, c.fx.get(&format!("render_rgb_{which}")));
        let d_depth = max_abs_diff(&view.depth_m, c.fx.get(&format!("render_depth_{which}")));
        eprintln!("render {which}: rgb max|diff| = {d_rgb:.3e}, depth max|diff| = {d_depth:.3e} m");
        assert!(d_rgb <= 2e-3, "rgb {which} differs by {d_rgb}");
        assert!(d_depth <= 5e-3, "depth {which} differs by {d_depth}");
    }
}

#[test]
fn large_encoder_matches_pytorch() {
    if let Some(c) = case("large") {
        check_encoder(&c);
    }
}

#[test]
fn large_fusion_matches_pytorch() {
    if let Some(c) = case("large") {
        check_fusion(&c);
    }
}

#[test]
fn large_mean_fusion_differs_only_by_the_pseudo_count() {
    if let Some(c) = case("large") {
        check_mean_fusion(&c);
    }
}

#[test]
fn large_mlp_probe_matches_pytorch() {
    if let Some(c) = case("large") {
        check_mlp_probe(&c);
    }
}

#[test]
fn large_render_matches_pytorch() {
    if let Some(c) = case("large") {
        check_render(&c);
    }
}

#[test]
fn small_encoder_matches_pytorch() {
    if let Some(c) = case("small") {
        check_encoder(&c);
    }
}

#[test]
fn small_fusion_matches_pytorch() {
    if let Some(c) = case("small") {
        check_fusion(&c);
    }
}

#[test]
fn small_mlp_probe_matches_pytorch() {
    if let Some(c) = case("small") {
        check_mlp_probe(&c);
    }
}

#[test]
fn small_render_matches_pytorch() {
    if let Some(c) = case("small") {
        check_render(&c);
    }
}

/// The fast preview (half-resolution exact rays) and the coarse-to-fine sampling against the exact render of
/// the fixture map: with a coarse stride of 1 every sample is taken (only what lies behind an opaque ray is
/// dropped), and the fast preview stays a faithful picture of the exact one.
#[test]
fn fast_renders_stay_close_to_the_exact_render() {
    use lernr::map::render::{render_view_mode, render_view_with, RenderMode, Sampling};
    let Some(c) = case("large") else { return };
    let cfg = &c.model.config;
    let map = fixture_map(&c);
    for which in ["seen", "novel"] {
        let pose = rigid_inverse(&c.fx.matrix(&format!("render_pose_{which}"), 0));
        let exact = render_view(&c.model, &map, &pose, cfg.nerf_res).unwrap();
        let every = render_view_with(
            &c.model,
            &map,
            &pose,
            cfg.nerf_res,
            Sampling::CoarseToFine { stride: 1 },
        )
        .unwrap();
        let d = max_abs_diff(&every.rgb, &exact.rgb);
        assert!(
            d <= 2e-3,
            "{which}: stride 1 differs from the exact render by {d}"
        );
        let all_samples = cfg.nerf_res * cfg.nerf_res * cfg.samples_per_ray;
        assert!(every.samples_evaluated <= all_samples);
        // The fixture room's walls make rays opaque: the exact render stops them (early termination).
        assert!(exact.samples_evaluated < all_samples);
        let fast = render_view_mode(&c.model, &map, &pose, cfg.nerf_res, RenderMode::Fast).unwrap();
        assert_eq!(
            (fast.rgb.len(), fast.depth_m.len()),
            (exact.rgb.len(), exact.depth_m.len())
        );
        assert!(fast.samples_evaluated * 4 < all_samples);
        let mse = fast
            .rgb
            .iter()
            .zip(&exact.rgb)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / exact.rgb.len() as f64;
        let psnr = -10.0 * mse.max(1e-12).log10();
        eprintln!("{which}: fast preview {psnr:.1} dB PSNR against the exact render");
        // The fixture room is a fine checkerboard, the hardest case for half-resolution rays (27.9 / 22.9 dB
        // when written; simulated apartments: ~35 dB, docs/performance.md#fast-previews).
        assert!(psnr >= 20.0, "{which}: fast preview only {psnr:.1} dB");
    }
}
