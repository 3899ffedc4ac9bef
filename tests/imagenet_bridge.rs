//! The household model's training-free ImageNet bridge (`lernr::vl::imagenet`): real photographs find their
//! words, and the bridge computes what the pretrained network says (its own top, not the household tower's
//! fine-tuned one), per cell as on the whole picture.

mod common;

use std::path::{Path, PathBuf};

use lernr::models::efficientnet_lite::{EfficientNetLite, DEFAULT_EFFICIENTNET_DIR};
use lernr::models::household::DEFAULT_HOUSEHOLD_DIR;
use lernr::models::minilm::DEFAULT_MINILM_DIR;
use lernr::vl::imagenet::{BridgeSource, BRIDGE_DENSE_TEMPERATURE};
use lernr::vl::{HouseholdVl, VisionLanguage};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn household(weight: f32) -> HouseholdVl {
    let source = BridgeSource {
        labels_dir: root().join(lernr::vl::imagenet::DEFAULT_IMAGENET_LABELS_DIR),
        ..BridgeSource::with_weight(weight)
    };
    HouseholdVl::load_with_bridge(
        &root().join(DEFAULT_HOUSEHOLD_DIR),
        &root().join(DEFAULT_MINILM_DIR),
        Some(&source),
    )
    .expect("household model, MiniLM, EfficientNet-Lite0 and the ImageNet class names (scripts/fetch-*.sh)")
}

fn cosine_ranking(vl: &HouseholdVl, picture: &Path, phrases: &[&str]) -> Vec<(String, f32)> {
    let image = image::open(picture)
        .unwrap_or_else(|e| panic!("{}: {e}", picture.display()))
        .to_rgb8();
    let e = vl.embed_image(&image).unwrap();
    let texts = vl.embed_texts(phrases).unwrap();
    let mut ranked: Vec<(String, f32)> = phrases
        .iter()
        .zip(&texts)
        .map(|(p, t)| (p.to_string(), t.iter().zip(&e).map(|(a, b)| a * b).sum()))
        .collect();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    ranked
}

/// The 20 household classes' phrases and "a cat", "a person", "a rocket", as the issue words them, then the
/// names of the other photographed things.
fn phrases() -> Vec<String> {
    let mut p: Vec<String> = lernr::core::labels::ObjectClass::ALL
        .iter()
        .map(|c| format!("a {}", c.phrase()))
        .collect();
    p.extend(
        ["a cat", "a person", "a rocket", "a motorcycle", "a clock"]
            .iter()
            .map(|s| s.to_string()),
    );
    p
}

#[test]
fn real_photographs_rank_their_phrase_first() {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    let photos = std::env::var_os("LERNR_PHOTOS")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(std::env::var("HOME").unwrap_or_default()).join(".cache/lernr/photos")
        });
    let under_ci = std::env::var("CI").is_ok_and(|v| v == "true");
    assert!(
        photos.join(".complete").is_file() || !under_ci,
        "no photographs in {} (scripts/fetch-photos.sh)",
        photos.display()
    );
    let fixtures = shared.join("fixtures/images");
    let mut cases: Vec<(PathBuf, &str)> = vec![
        (fixtures.join("coffee.png"), "a cup"),
        (fixtures.join("chelsea.png"), "a cat"),
        (fixtures.join("rocket.jpg"), "a rocket"),
        (fixtures.join("astronaut.png"), "a person"),
    ];
    if photos.join(".complete").is_file() {
        cases.extend([
            (photos.join("motorcycle_left.png"), "a motorcycle"),
            (photos.join("motorcycle_right.png"), "a motorcycle"),
            (photos.join("clock_motion.png"), "a clock"),
        ]);
    }
    let phrases = phrases();
    let refs: Vec<&str> = phrases.iter().map(String::as_str).collect();
    let bridge = household(1.0);
    let heads = household(0.0);
    for (picture, want) in &cases {
        let ranked = cosine_ranking(&bridge, picture, &refs);
        let by_heads = cosine_ranking(&heads, picture, &refs);
        println!(
            "{}: bridge {:?} | heads alone {:?}",
            picture.display(),
            &ranked[..3],
            &by_heads[..3]
        );
        assert_eq!(
            ranked[0].0,
            *want,
            "{}: {:?}",
            picture.display(),
            &ranked[..5]
        );
    }
    // What ImageNet has no class for is out of the bridge's reach (camera: "tripod" at p = 0.94; coins:
    // "golf ball"; moon: "nematode"): printed, not asserted.
    if photos.join(".complete").is_file() {
        for name in ["camera.png", "coins.png", "moon.png"] {
            let ranked = cosine_ranking(&bridge, &photos.join(name), &refs);
            println!("{name} (outside ImageNet's classes): {:?}", &ranked[..3]);
        }
    }
}

/// The bridge's dense features and frame embedding, from the household tower's pass (which fine-tuned blocks
/// 14… of its backbone), equal a fresh pass of the pretrained network: its head map, the classifier per cell,
/// the softmax at the bridge's temperature, the class embeddings averaged by it; each stride-16 patch takes
/// its stride-32 cell's. The frame embedding takes the cells' mean logits.
#[test]
fn bridge_reads_the_pretrained_network() {
    let vl = household(1.0);
    let bridge = vl.bridge().expect("bridge on");
    assert_eq!(
        vl.tower.config.backbone.as_ref().unwrap().tuned_from_block,
        Some(14),
        "the shipped tower fine-tuned its top: the bridge must not read it"
    );
    let net = EfficientNetLite::load(&root().join(DEFAULT_EFFICIENTNET_DIR)).unwrap();
    let s = vl.tower.config.image_size;
    let im = image::open(root().join("../shared/fixtures/images/coffee.png"))
        .map(|i| i.to_rgb8())
        .unwrap_or_else(|_| {
            image::RgbImage::from_fn(200, 160, |x, y| image::Rgb([x as u8, y as u8, 90]))
        });
    let rgb = lernr::core::image::square_rgb(&im, s);

    // Class embeddings as the bridge documents them.
    let prompts = bridge.class_prompts();
    assert_eq!(prompts.len(), 1000);
    assert!(
        prompts[967].contains(&"a cup".to_string()),
        "{:?}",
        prompts[967]
    );
    assert!(
        prompts[285].contains(&"an Egyptian cat".to_string()),
        "{:?}",
        prompts[285]
    );
    let flat: Vec<&str> = prompts.iter().flatten().map(String::as_str).collect();
    let embedded: Vec<Vec<f32>> = flat
        .chunks(100)
        .flat_map(|c| vl.text.embed_texts(c).unwrap())
        .collect();
    let mut next = embedded.iter();
    let classes: Vec<Vec<f32>> = prompts
        .iter()
        .map(|p| {
            let mut m = vec![0f32; embedded[0].len()];
            for row in next.by_ref().take(p.len()) {
                m.iter_mut().zip(row).for_each(|(a, b)| *a += b);
            }
            unit(m)
        })
        .collect();
    let mix = |logits: &[f32], t: f32| -> Vec<f32> {
        let max = logits.iter().cloned().fold(f32::MIN, f32::max);
        let w: Vec<f32> = logits.iter().map(|l| ((l - max) / t).exp()).collect();
        let total: f32 = w.iter().sum();
        let mut m = vec![0f32; classes[0].len()];
        for (wk, e) in w.iter().zip(&classes) {
            m.iter_mut().zip(e).for_each(|(a, b)| *a += wk / total * b);
        }
        unit(m)
    };

    let f = net.features(&rgb, s, s, &[], true, 1);
    let (head, hh, hw) = f.head.clone().unwrap();
    let logits = net.classify_positions(&head, 1).unwrap();
    let cells: Vec<Vec<f32>> = logits
        .chunks(1000)
        .map(|l| mix(l, BRIDGE_DENSE_TEMPERATURE))
        .collect();
    let dense = vl.dense_frames(&[&rgb], s, s).unwrap().remove(0);
    let g = dense.grid_w;
    for p in 0..dense.grid_h * g {
        let (y, x) = (p / g, p % g);
        let want = &cells[(y / 2).min(hh - 1) * hw + (x / 2).min(hw - 1)];
        let got = &dense.data[p * dense.dim..(p + 1) * dense.dim];
        let err = want
            .iter()
            .zip(got)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(err < 1e-4, "patch {p}: max error {err}");
    }
    let mean: Vec<f32> = (0..1000)
        .map(|k| logits.chunks(1000).map(|l| l[k]).sum::<f32>() / (hh * hw) as f32)
        .collect();
    let want = mix(&mean, bridge.identity().global_temperature);
    let got = vl.embed_frames(&[&rgb], s, s).unwrap().remove(0);
    let err = want
        .iter()
        .zip(&got)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(err < 1e-4, "frame embedding: max error {err}");
}

/// The classifier per position pools to the classifier on the pooled map (it is linear): the mean of
/// `classify_positions` over the head map is `classify`'s logits.
#[test]
fn per_position_logits_pool_to_the_picture_logits() {
    let net = EfficientNetLite::load(&root().join(DEFAULT_EFFICIENTNET_DIR)).unwrap();
    let rgb: Vec<f32> = (0..3 * 224 * 224)
        .map(|i| ((i * 31) % 253) as f32 / 253.0)
        .collect();
    let f = net.features(&rgb, 224, 224, &[], true, 1);
    let (head, h, w) = f.head.clone().unwrap();
    assert_eq!((h, w), (7, 7));
    let per = net.classify_positions(&head, 2).unwrap();
    let whole = net.classify_features(&f).unwrap();
    for k in 0..1000 {
        let mean = per.chunks(1000).map(|l| l[k]).sum::<f32>() / 49.0;
        assert!(
            (mean - whole[k]).abs() < 1e-3,
            "class {k}: {mean} vs {}",
            whole[k]
        );
    }
}

#[test]
fn bad_bridge_settings_are_refused() {
    common::lernr_refuses(
        &["clip", "text", "a cup", "--bridge", "1.5"],
        "expected 0 (the trained heads alone) to 1",
    );
    // Checked even where the weight would turn the bridge off.
    common::lernr_refuses(
        &["clip", "text", "a cup", "--bridge=-0.5"],
        "expected 0 (the trained heads alone) to 1",
    );
    common::lernr_refuses(
        &[
            "clip",
            "text",
            "a cup",
            "--bridge",
            "0",
            "--bridge-temperature",
            "0",
        ],
        "expected a positive number",
    );
    common::lernr_refuses(
        &[
            "clip",
            "text",
            "a cup",
            "--bridge",
            "1",
            "--imagenet-labels",
            "/nonexistent",
        ],
        "fetch-imagenet-labels.sh",
    );
}

fn unit(mut v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
    v.iter_mut().for_each(|x| *x /= n);
    v
}

/// A map built with the bridge records it (`lernr info` says so); queries without flags take the map's own
/// setting, and another setting is refused with both named.
#[test]
fn a_bridged_map_keeps_its_setting_through_the_cli() {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    let assets = tempfile::tempdir().unwrap();
    common::tiny_assets::write_tiny_assets(assets.path());
    let dir = tempfile::tempdir().unwrap();
    let sim = dir.path().join("sim");
    let (a, s) = (assets.path().to_str().unwrap(), sim.to_str().unwrap());
    common::lernr(&[
        "sim", "--seed", "4", "--split", "eval", "-o", s, "--frames", "12", "--assets", a,
    ]);
    let map = dir.path().join("map.safetensors");
    let m = map.to_str().unwrap();
    let weights = shared.join("models/rnr/autoenc_large.ckpt");
    common::lernr(&[
        "build",
        s,
        "-o",
        m,
        "--weights",
        weights.to_str().unwrap(),
        "--bridge",
        "1",
    ]);
    let vl = lernr::map::load_map(&map).unwrap().vl.unwrap();
    let bridge = vl.identity.bridge.expect("the map records its bridge");
    assert_eq!((bridge.weight, bridge.gate), (1.0, None));
    let info = common::lernr(&["info", m]);
    let info = String::from_utf8_lossy(&info.stdout);
    assert!(info.contains("+ ImageNet bridge (weight 1)"), "{info}");
    let out = common::lernr(&["query", m, "a chair", "--json"]);
    assert!(out.stdout.starts_with(b"{") || out.stdout.starts_with(b"["));
    common::lernr_refuses(&["query", m, "a chair", "--bridge", "0"], "--bridge 1");
}
