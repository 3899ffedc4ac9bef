//! Tests of the household module.

use super::*;

use candle_core::Tensor;
use candle_nn::VarBuilder;

use candle_core::{DType, Device};

#[test]
fn seeded_dropout_repeats_with_its_seed_and_keeps_the_mean() {
    use crate::core::rng::SimRng;
    let x = Tensor::ones((100, 100), DType::F32, &Device::Cpu).unwrap();
    let run = |seed: u64| -> Vec<f32> {
        let mut d = SeededDropout::new(0.2, SimRng::new(seed, 19)).unwrap();
        d.apply(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    };
    let (a, b, c) = (run(1), run(1), run(2));
    assert_eq!(a, b, "same seed, same mask");
    assert_ne!(a, c, "another seed, another mask");
    // Kept elements scaled by 1 / (1 − 0.2) = 1.25, about a fifth zeroed.
    assert!(a.iter().all(|&v| v == 0.0 || v == 1.25));
    let dropped = a.iter().filter(|&&v| v == 0.0).count() as f64 / a.len() as f64;
    assert!((dropped - 0.2).abs() < 0.02, "dropped {dropped}");
    let mut none = SeededDropout::new(0.0, SimRng::new(1, 19)).unwrap();
    assert_eq!(
        none.apply(&x)
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
        1e4
    );
    assert!(SeededDropout::new(1.0, SimRng::new(1, 19)).is_err());
}

#[test]
fn shapes_follow_the_config() {
    let cfg = HouseholdVlConfig::default();
    assert_eq!(cfg.grid(), 8);
    let vm = candle_nn::VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let tower = HouseholdImageTower::new(vb, &cfg).unwrap();
    let x = Tensor::zeros((2, 3, 128, 128), DType::F32, &Device::Cpu).unwrap();
    let (patches, global) = tower.forward(&tower.normalize(&x).unwrap()).unwrap();
    assert_eq!(patches.dims(), &[2, 384, 8, 8]);
    assert_eq!(global.dims(), &[2, 384]);
}

#[test]
fn fast_inference_matches_the_training_forward_pass() {
    // Random (Kaiming-initialised) weights, a non-trivial frame: the SIMD path and candle's autograd-ready
    // forward pass compute the same patch and global embeddings — for the shipped architecture and for a
    // deeper one with global context.
    let deeper = HouseholdVlConfig {
        channels: vec![16, 24, 32, 40, 48, 48],
        strides: vec![2, 2, 2, 2, 1, 1],
        global_context: true,
        batch_norm: false,
        ..HouseholdVlConfig::default()
    };
    let plain = HouseholdVlConfig {
        batch_norm: false,
        ..HouseholdVlConfig::default()
    };
    let centre_pooled = HouseholdVlConfig {
        centre_pooling_sigma_patches: Some(2.0),
        ..HouseholdVlConfig::default()
    };
    for cfg in [HouseholdVlConfig::default(), deeper, plain, centre_pooled] {
        check_fast_tower(&cfg);
    }
}

#[test]
fn config_hash_tells_architectures_apart() {
    let shipped = HouseholdVlConfig::default();
    let centred = HouseholdVlConfig {
        centre_pooling_sigma_patches: Some(2.0),
        ..HouseholdVlConfig::default()
    };
    assert_eq!(shipped.sha256().unwrap(), shipped.clone().sha256().unwrap());
    assert_ne!(shipped.sha256().unwrap(), centred.sha256().unwrap());
    assert_eq!(shipped.sha256().unwrap().len(), 64);
}

#[test]
fn pooling_weights_are_uniform_or_a_centred_gaussian() {
    let plain = HouseholdVlConfig::default().pooling_weights();
    assert_eq!(plain.len(), 64);
    assert!(plain.iter().all(|w| (w - 1.0 / 64.0).abs() < 1e-7));
    let cfg = HouseholdVlConfig {
        centre_pooling_sigma_patches: Some(2.0),
        ..HouseholdVlConfig::default()
    };
    let w = cfg.pooling_weights();
    assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    // 8 × 8 grid, centre (3.5, 3.5): the corner (0, 0) is at r² = 2 · 3.5² = 24.5 from it, patch (3, 3)
    // at r² = 2 · 0.5² = 0.5; their weights' ratio is exp(−(24.5 − 0.5) / (2 · 2²)) = exp(−3).
    let ratio = w[0] / w[3 * 8 + 3];
    assert!(
        (ratio - (-(24.5f32 - 0.5) / 8.0).exp()).abs() < 1e-6,
        "{ratio}"
    );
    // Symmetric under flips and transposition.
    for p in 0..64 {
        let (y, x) = (p / 8, p % 8);
        assert!((w[p] - w[y * 8 + (7 - x)]).abs() < 1e-7);
        assert!((w[p] - w[x * 8 + y]).abs() < 1e-7);
    }
}

fn check_fast_tower(cfg: &HouseholdVlConfig) {
    let vm = candle_nn::VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let tower = HouseholdImageTower::new(vb, cfg).unwrap();
    // Non-zero biases too (the initialiser may leave them at zero), and batch-norm statistics and scales
    // away from the identity.
    for (name, var) in vm.data().lock().unwrap().iter() {
        let n = var.elem_count();
        let pattern = |lo: f32, step: f32| -> Vec<f32> {
            (0..n).map(|i| lo + ((i * 7) % 11) as f32 * step).collect()
        };
        let values = if name.ends_with("running_var") || name.ends_with("bn0.weight") {
            pattern(0.5, 0.1)
        } else if name.ends_with("bias") || name.ends_with("running_mean") {
            pattern(-0.05, 0.01)
        } else if name.starts_with("bn") && name.ends_with("weight") {
            pattern(0.8, 0.04)
        } else {
            continue;
        };
        var.set(&Tensor::from_vec(values, n, &Device::Cpu).unwrap())
            .unwrap();
    }
    let s = cfg.image_size;
    let rgb: Vec<f32> = (0..3 * s * s)
        .map(|i| ((i * 37) % 251) as f32 / 251.0)
        .collect();
    let x = Tensor::from_vec(rgb.clone(), (1, 3, s, s), &Device::Cpu).unwrap();
    let (patches, global) = tower.forward(&tower.normalize(&x).unwrap()).unwrap();
    let (e, g) = (cfg.embed_dim, cfg.grid());
    let want_patches: Vec<f32> = patches
        .permute((0, 2, 3, 1))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let want_global: Vec<f32> = global.flatten_all().unwrap().to_vec1().unwrap();
    let fast = FastTower::new(&tower).unwrap();
    for threads in [1, 2] {
        let (got_patches, got_global, _) = fast.forward_frame_with_taps(cfg, &rgb, threads, None);
        assert_eq!(got_patches.len(), g * g * e);
        let scale = want_patches.iter().fold(0f32, |m, v| m.max(v.abs()));
        let err = got_patches
            .iter()
            .zip(&want_patches)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            err <= 1e-4 * scale.max(1.0),
            "patches: max error {err} (scale {scale})"
        );
        let err = got_global
            .iter()
            .zip(&want_global)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(err <= 1e-4, "global: max error {err}");
    }
    assert!(
        want_global.iter().any(|v| v.abs() > 1e-3),
        "degenerate test input"
    );
}

#[test]
fn query_prompts_follow_the_training_labels() {
    assert_eq!(query_prompt("couch"), "a couch");
    assert_eq!(query_prompt(" oven "), "an oven");
    assert_eq!(query_prompt("potted plant"), "a potted plant");
    assert_eq!(query_prompt("the floor"), "the floor");
    assert_eq!(query_prompt("a cup of coffee"), "a cup of coffee");
    assert_eq!(query_prompt("where can I sit?"), "where can I sit?");
}
