//! EfficientNet-Lite0 (ImageNet-pretrained, fetched by scripts/fetch-efficientnet.sh) recognises real
//! photographs: the port (folded batch norms, TensorFlow "same" padding, ReLU6) computes what the network
//! learned.

use std::path::PathBuf;

use lernr::models::efficientnet_lite::{EfficientNetLite, DEFAULT_EFFICIENTNET_DIR};

fn top5(logits: &[f32]) -> Vec<(usize, f32)> {
    let max = logits.iter().cloned().fold(f32::MIN, f32::max);
    let total: f32 = logits.iter().map(|v| (v - max).exp()).sum();
    let mut p: Vec<(usize, f32)> = logits
        .iter()
        .enumerate()
        .map(|(i, v)| (i, (v - max).exp() / total))
        .collect();
    p.sort_by(|a, b| b.1.total_cmp(&a.1));
    p.truncate(5);
    p
}

#[test]
fn imagenet_classes_of_real_photographs() {
    let shared = std::env::var("LERNR_SHARED").unwrap_or_else(|_| "../shared".into());
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    // Lite0 (the household model's backbone) and Lite2 (the larger variant; both fetched by .ci/run), each
    // at its own training resolution.
    for (name, dir, side) in [
        (
            "efficientnet-lite0",
            root.join(DEFAULT_EFFICIENTNET_DIR),
            224usize,
        ),
        (
            "efficientnet-lite2",
            root.join("models/efficientnet-lite2"),
            260,
        ),
    ] {
        let net = EfficientNetLite::load_named(&dir, name).unwrap_or_else(|e| {
            panic!("{name} weights (scripts/fetch-efficientnet.sh --variant …): {e}")
        });
        // ImageNet-1k indices: 504 coffee mug, 967 espresso, 968 cup; 281 tabby, 282 tiger cat, 285
        // Egyptian cat.
        for (file, wanted) in [
            ("coffee.png", &[504usize, 967, 968][..]),
            ("chelsea.png", &[281, 282, 285][..]),
        ] {
            let path = PathBuf::from(&shared).join("fixtures/images").join(file);
            let im = image::open(&path).unwrap().to_rgb8();
            let im = image::imageops::resize(
                &im,
                side as u32,
                side as u32,
                image::imageops::FilterType::Triangle,
            );
            let rgb = lernr::core::image::image_to_rgb(&im);
            let logits = net.classify(&rgb, side, side).unwrap();
            let best = top5(&logits);
            println!("{name} {file}: {best:?}");
            assert!(wanted.contains(&best[0].0), "{name} {file}: top-5 {best:?}");
        }
    }
}

#[test]
fn a_variant_refuses_another_variants_weights() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let Err(err) =
        EfficientNetLite::load_named(&root.join(DEFAULT_EFFICIENTNET_DIR), "efficientnet-lite2")
    else {
        panic!("Lite0's weights are not Lite2's");
    };
    assert!(
        err.to_string().contains("not efficientnet-lite2 weights"),
        "{err}"
    );
    let Err(err) =
        EfficientNetLite::load_named(&root.join(DEFAULT_EFFICIENTNET_DIR), "efficientnet-b7")
    else {
        panic!("an unknown variant");
    };
    assert!(err.to_string().contains("unknown backbone"), "{err}");
}

/// The v3 tower's two forward passes agree: candle's (`forward_rgb_t`, which training's evaluation and
/// the heads' autograd use) and the inference path of `HouseholdVl` (plain buffers, folded GEMMs), on random
/// heads with non-trivial feature statistics, linear and with a hidden layer.
#[test]
fn backbone_tower_inference_matches_the_candle_heads() {
    use candle_core::{DType, Device, Tensor};
    use lernr::models::household::{HouseholdImageTower, HouseholdVlConfig, BACKBONE_NORM_TENSORS};
    use lernr::vl::HouseholdVl;
    use std::sync::Arc;
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let net = Arc::new(EfficientNetLite::load(&root.join(DEFAULT_EFFICIENTNET_DIR)).unwrap());
    for hidden in [0, 48] {
        let cfg = HouseholdVlConfig::efficientnet_lite0(hidden, None);
        let vm = candle_nn::VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let tower = HouseholdImageTower::new(vb, &cfg)
            .unwrap()
            .with_backbone(net.clone());
        let f = cfg.backbone_feature_dim();
        for (k, name) in BACKBONE_NORM_TENSORS.iter().enumerate() {
            let values: Vec<f32> = (0..f)
                .map(|i| {
                    if k % 2 == 0 {
                        ((i * 7) % 13) as f32 * 0.05
                    } else {
                        0.5 + ((i * 3) % 5) as f32 * 0.2
                    }
                })
                .collect();
            vm.data().lock().unwrap()[*name]
                .set(&Tensor::from_vec(values, f, &Device::Cpu).unwrap())
                .unwrap();
        }
        let s = cfg.image_size;
        let rgb: Vec<f32> = (0..3 * s * s)
            .map(|i| ((i * 37) % 251) as f32 / 251.0)
            .collect();
        let x = Tensor::from_vec(rgb.clone(), (1, 3, s, s), &Device::Cpu).unwrap();
        let (patches, global) = tower.forward_rgb_t(&x, false).unwrap();
        let unit = |v: Vec<f32>| -> Vec<f32> {
            let n = v.iter().map(|a| a * a).sum::<f32>().sqrt();
            v.iter().map(|a| a / n).collect()
        };
        let e = cfg.embed_dim;
        let want_patches: Vec<f32> = patches
            .permute((0, 2, 3, 1))
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let want_global = unit(global.flatten_all().unwrap().to_vec1().unwrap());
        let text = lernr::models::minilm::MiniLmTextTower::load(
            root.join(lernr::models::minilm::DEFAULT_MINILM_DIR),
        )
        .unwrap();
        let weights = std::env::temp_dir().join(format!("lernr-v3-parity-{hidden}.safetensors"));
        vm.save(&weights).unwrap();
        let vl = HouseholdVl::from_parts(tower, text, weights.clone()).unwrap();
        let (dense, globals) = vl.embed_frames_both(&[&rgb], s, s).unwrap();
        let _ = std::fs::remove_file(&weights);
        assert_eq!((dense[0].grid_h, dense[0].grid_w, dense[0].dim), (8, 8, e));
        for (p, got) in dense[0].data.chunks(e).enumerate() {
            let want = unit(want_patches[p * e..(p + 1) * e].to_vec());
            let err = got
                .iter()
                .zip(&want)
                .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(err < 1e-4, "hidden {hidden}, patch {p}: max error {err}");
        }
        let err = globals[0]
            .iter()
            .zip(&want_global)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(err < 1e-4, "hidden {hidden}, global: max error {err}");
    }
}

/// The fine-tunable top (`TunedTop`, candle, differentiated in training) computes what the inference network
/// computes from the same block output — with the pretrained weights, and after changing them and swapping them
/// into the network with `replace_top` (the path a fine-tuned household model loads through).
#[test]
fn tuned_top_matches_the_inference_network() {
    use candle_core::{DType, Device, Tensor};
    use lernr::models::efficientnet_lite::TunedTop;
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let net = EfficientNetLite::load(&root.join(DEFAULT_EFFICIENTNET_DIR)).unwrap();
    let s = 128;
    let rgb: Vec<f32> = (0..3 * s * s)
        .map(|i| ((i * 37) % 251) as f32 / 251.0)
        .collect();
    let from = 14;
    let max_err =
        |a: &[f32], b: &[f32]| a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    let top_of = |tensors: &[(String, Vec<usize>, Vec<f32>)]| {
        let map = tensors
            .iter()
            .map(|(n, shape, v)| {
                (
                    n.clone(),
                    Tensor::from_vec(v.clone(), shape.as_slice(), &Device::Cpu).unwrap(),
                )
            })
            .collect();
        candle_nn::VarBuilder::from_tensors(map, DType::F32, &Device::Cpu)
    };
    let pretrained = net.top_tensors(from);
    // Changed weights: every value scaled by 1 ± 0.3, deterministically.
    let changed: Vec<_> = pretrained
        .iter()
        .map(|(n, shape, v)| {
            let v = v
                .iter()
                .enumerate()
                .map(|(i, x)| x * (1.0 + 0.3 * ((i * 7919) as f32).sin()))
                .collect();
            (n.clone(), shape.clone(), v)
        })
        .collect();
    let mut swapped = net.clone();
    swapped.replace_top(&top_of(&changed), from).unwrap();
    for (tensors, network) in [(&pretrained, &net), (&changed, &swapped)] {
        let f = network.features(&rgb, s, s, &[from - 1], true, 1);
        let (block_out, c, h, w) = &f.taps[0];
        let (head, hh, hw) = f.head.as_ref().unwrap();
        assert_eq!((*h, *w, *hh, *hw), (4, 4, 4, 4));
        let top = TunedTop::new(top_of(tensors), &network.config, from).unwrap();
        let x = Tensor::from_vec(block_out.clone(), (1, *h, *w, *c), &Device::Cpu).unwrap();
        let got: Vec<f32> = top
            .forward(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let scale = head.iter().fold(0f32, |m, v| m.max(v.abs()));
        let err = max_err(&got, head);
        assert!(
            scale > 0.1 && err < 1e-4 * scale.max(1.0),
            "max error {err} (scale {scale})"
        );
        let (direct, _, _) = network.head_from(block_out, *h, *w, from, 1);
        assert!(max_err(&direct, head) < 1e-5);
    }
    // The changed weights change the output: the swap took effect.
    let a = net.features(&rgb, s, s, &[], true, 1).head.unwrap().0;
    let b = swapped.features(&rgb, s, s, &[], true, 1).head.unwrap().0;
    assert!(max_err(&a, &b) > 1e-2);
    // Blocks that change resolution cannot be fine-tuned.
    assert!(EfficientNetLite::check_tunable(&net.config, 11).is_err());
    assert!(EfficientNetLite::check_tunable(&net.config, 16).is_err());
}
