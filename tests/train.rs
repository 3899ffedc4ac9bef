//! Household VL training (feature `train`): samples from simulated frames, a short training run lowers the loss,
//! and the saved weights load into the inference tower with identical outputs.
#![cfg(feature = "train")]

mod common;

use candle_core::{DType, Device, Tensor, D};
use candle_nn::VarBuilder;
use lernr::models::household::{HouseholdImageTower, HouseholdVlConfig};
use lernr::sim::catalog::AssetLibrary;
use lernr::sim::classes::Split;
use lernr::sim::dataset::label_vocabulary;
use lernr::tasks::train::household::{
    collect_samples, evaluate, planned_steps, save, train, DataConfig, TrainConfig,
};

/// The tiny asset set in a temporary folder (kept alive by the returned guard) and its library.
fn tiny_library() -> (tempfile::TempDir, AssetLibrary) {
    let dir = tempfile::tempdir().unwrap();
    common::tiny_assets::write_tiny_assets(dir.path());
    let library = AssetLibrary::open(dir.path()).unwrap();
    (dir, library)
}

/// A four-layer tower on 64-px images (an 8 × 8 grid of 32-d patches): quick to run in tests.
fn tiny_model() -> HouseholdVlConfig {
    HouseholdVlConfig {
        image_size: 64,
        channels: vec![8, 16, 16, 16],
        strides: vec![2, 2, 2, 1],
        embed_dim: 32,
        ..HouseholdVlConfig::default()
    }
}

/// Largest absolute element-wise difference of two tensors.
fn max_abs_diff(p: Tensor, q: Tensor) -> f32 {
    (p - q)
        .and_then(|d| d.abs()?.max_all()?.to_scalar::<f32>())
        .unwrap()
}

/// Random unit-norm label embeddings `[labels, dim]` (stand-ins for MiniLM's).
/// Trains the heads again with `cfg` and asserts the same weights as `trained` (seeded through and through,
/// the dropout masks too).
fn assert_retrains_the_same(
    trained: &candle_nn::VarMap,
    (frames, crops, labels): (
        &[lernr::tasks::train::household::Sample],
        &[lernr::tasks::train::household::Sample],
        &Tensor,
    ),
    model: &HouseholdVlConfig,
    cfg: &TrainConfig,
    net: std::sync::Arc<lernr::models::efficientnet_lite::EfficientNetLite>,
) {
    use lernr::tasks::train::household::{train_heads, variable_values};
    let (again, _) = train_heads(
        frames,
        crops,
        labels,
        model,
        cfg,
        net,
        &|_, _| {},
        &|_, _, _, _| {},
    )
    .unwrap();
    assert!(
        variable_values(trained).unwrap() == variable_values(&again).unwrap(),
        "two runs with one seed trained different weights"
    );
}

fn random_unit_labels(dim: usize, device: &Device) -> Tensor {
    let labels = Tensor::randn(0f32, 1.0, (label_vocabulary().len(), dim), device).unwrap();
    let norms = labels
        .sqr()
        .unwrap()
        .sum_keepdim(D::Minus1)
        .unwrap()
        .sqrt()
        .unwrap();
    labels.broadcast_div(&norms).unwrap()
}

#[test]
fn short_training_lowers_the_loss_and_round_trips() {
    let (dir, library) = tiny_library();
    let model = HouseholdVlConfig {
        global_context: true,
        batch_norm: true,
        ..tiny_model()
    };
    let data = DataConfig {
        split: Split::Train,
        first_seed: 1,
        scenes: 1,
        frames_per_scene: 80,
        frame_stride: 4,
        views_per_object: 0,
        recolour_prob: 0.0,
        furniture_stretch: 1.0,
        model_share: 1.0,
    };
    let (frames, crops) = collect_samples(&library, &data, &model).unwrap();
    assert_eq!(frames.len(), 20);
    assert!(frames
        .iter()
        .all(|f| f.rgb.len() == 3 * 64 * 64 && f.patch_labels.len() == 64));
    assert!(crops
        .iter()
        .all(|c| c.class.is_some() && c.rgb.len() == 3 * 64 * 64));
    // Every crop knows which of its pixels are the object (for background replacement).
    assert!(crops
        .iter()
        .all(|c| c.object_mask.len() == 64 * 64 && c.object_mask.iter().any(|m| *m)));
    let device = Device::Cpu;
    let labels = random_unit_labels(32, &device);
    let losses = std::sync::Mutex::new(Vec::new());
    let cfg = TrainConfig {
        seed: 3,
        epochs: 6,
        batch: 8,
        learning_rate: 3e-3,
        weight_decay: 1e-4,
        backbone_learning_rate: 1e-4,
        background_swap: 0.5,
        crop_patches: true,
    };
    let epochs_done = std::sync::Mutex::new(0);
    let (vm, tower) = train(
        &frames,
        &crops,
        None,
        &labels,
        &model,
        &cfg,
        &|_, _, l| losses.lock().unwrap().push(l),
        &|_, _| {
            *epochs_done.lock().unwrap() += 1;
            Ok(())
        },
    )
    .unwrap();
    assert_eq!(*epochs_done.lock().unwrap(), cfg.epochs);
    let losses = losses.into_inner().unwrap();
    let k = 4.min(losses.len() / 2);
    let first: f32 = losses[..k].iter().sum::<f32>() / k as f32;
    let last: f32 = losses[losses.len() - k..].iter().sum::<f32>() / k as f32;
    assert!(last < first, "loss {first} -> {last}");
    let acc = evaluate(&tower, &frames, &crops, &labels).unwrap();
    assert!((0.0..=1.0).contains(&acc.patch) && (0.0..=1.0).contains(&acc.crop_top1));
    // The crop confusion matrix agrees with the per-class counts: row sums are the crops of each class, the
    // diagonal the correct ones, and every crop is counted once.
    let n_classes = lernr::sim::classes::ObjectClass::ALL.len();
    assert_eq!(acc.crop_confusion.len(), n_classes);
    for (k, row) in acc.crop_confusion.iter().enumerate() {
        let (_, correct, total, _, _) = &acc.per_class[k];
        assert_eq!(row.iter().sum::<usize>(), *total, "row {k}");
        assert_eq!(row[k], *correct, "diagonal {k}");
    }
    let counted: usize = acc.crop_confusion.iter().flatten().sum();
    assert_eq!(counted, crops.iter().filter(|c| c.class.is_some()).count());

    // Saved weights load into the inference tower: same outputs.
    let path = dir.path().join("hvl.safetensors");
    save(&vm, &path).unwrap();
    // SAFETY: read-only map of the file just written.
    let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&path], DType::F32, &device) }.unwrap();
    let loaded = HouseholdImageTower::new(vb, &model).unwrap();
    let x = Tensor::rand(0f32, 1.0, (2, 3, 64, 64), &device).unwrap();
    let (a, ga) = tower.forward(&tower.normalize(&x).unwrap()).unwrap();
    let (b, gb) = loaded.forward(&loaded.normalize(&x).unwrap()).unwrap();
    let (diff, gdiff) = (max_abs_diff(a, b), max_abs_diff(ga, gb));
    assert!(
        diff == 0.0 && gdiff == 0.0,
        "training and inference towers differ: {diff} {gdiff}"
    );
}

/// `lernr train-vl FLAG=VALUE` fails for every value of `bad`, naming the flag and `what` (or "number") in its
/// error.
fn assert_train_vl_rejects(flag: &str, bad: &[&str], what: &str) {
    for value in bad {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_lernr"))
            .args([
                "train-vl",
                "-o",
                "unused.safetensors",
                &format!("{flag}={value}"),
            ])
            .output()
            .expect("run lernr");
        assert!(!out.status.success(), "{flag} {value} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(flag) && (err.contains(what) || err.contains("number")),
            "unclear error for {flag} {value}: {err}"
        );
    }
}

#[test]
fn train_vl_rejects_probabilities_outside_0_1() {
    for flag in ["--background-swap", "--recolour"] {
        assert_train_vl_rejects(flag, &["1.5", "-0.1", "half"], "probability");
    }
}

#[test]
fn train_vl_rejects_stretch_factors_outside_1_2() {
    assert_train_vl_rejects(
        "--stretch",
        &["0.5", "2.5", "NaN", "long"],
        "stretch factor",
    );
}

#[test]
fn train_vl_rejects_model_shares_outside_0_1() {
    assert_train_vl_rejects(
        "--model-share",
        &["0", "-0.5", "1.5", "NaN", "half"],
        "share",
    );
}

#[test]
fn recolouring_changes_the_furniture_colours_not_the_labels() {
    let (_dir, library) = tiny_library();
    let model = tiny_model();
    let data = |recolour_prob| DataConfig {
        split: Split::Train,
        first_seed: 1,
        scenes: 1,
        frames_per_scene: 24,
        frame_stride: 4,
        views_per_object: 1,
        recolour_prob,
        furniture_stretch: 1.0,
        model_share: 1.0,
    };
    let (frames, crops) = collect_samples(&library, &data(0.0), &model).unwrap();
    let (frames_r, crops_r) = collect_samples(&library, &data(1.0), &model).unwrap();
    assert_eq!(frames.len(), frames_r.len());
    assert_eq!(crops.len(), crops_r.len());
    assert!(!crops.is_empty());
    for (a, b) in frames.iter().zip(&frames_r) {
        assert_eq!(a.patch_labels, b.patch_labels);
    }
    // Every crop's object is shown in other colours; the pixels change inside its mask.
    let (side, grid) = (model.image_size, model.grid());
    let patch = side / grid;
    let n = side * side;
    for (a, b) in crops.iter().zip(&crops_r) {
        assert_eq!((a.class, &a.object_mask), (b.class, &b.object_mask));
        let changed = (0..n)
            .filter(|&i| a.object_mask[i])
            .filter(|&i| (0..3).any(|c| (a.rgb[c * n + i] - b.rgb[c * n + i]).abs() > 1e-3))
            .count();
        assert!(changed > 0, "a {:?} crop kept its colours", a.class);
    }
    // Floors, walls and ceilings keep theirs: a patch labelled with a surface is at least half that surface,
    // so at least half of its pixels are unchanged.
    let surfaces = lernr::sim::classes::ObjectClass::ALL.len() as u16;
    let mut surface_patches = 0;
    for (a, b) in frames.iter().zip(&frames_r) {
        for (p, label) in a.patch_labels.iter().enumerate() {
            if !label.is_some_and(|l| l >= surfaces) {
                continue;
            }
            surface_patches += 1;
            let (py, px) = (p / grid, p % grid);
            let same = (0..patch * patch)
                .map(|k| (py * patch + k / patch) * side + px * patch + k % patch)
                .filter(|&i| (0..3).all(|c| a.rgb[c * n + i] == b.rgb[c * n + i]))
                .count();
            assert!(
                2 * same >= patch * patch,
                "a surface patch changed: {same} of {} pixels kept",
                patch * patch
            );
        }
    }
    assert!(surface_patches > 0);
}

#[test]
fn fresh_scenes_feed_every_epoch_after_the_first() {
    let (_dir, library) = tiny_library();
    let model = HouseholdVlConfig {
        image_size: 32,
        channels: vec![4, 8, 8],
        strides: vec![2, 2, 2],
        embed_dim: 16,
        batch_norm: true,
        ..HouseholdVlConfig::default()
    };
    let data = |epoch: usize| DataConfig {
        split: Split::Train,
        first_seed: lernr::tasks::train::household::train_scene_seed(epoch, 0),
        scenes: 1,
        frames_per_scene: 24,
        frame_stride: 4,
        views_per_object: 0,
        recolour_prob: 0.0,
        furniture_stretch: 1.0,
        model_share: 1.0,
    };
    let (frames, crops) = collect_samples(&library, &data(0), &model).unwrap();
    let labels = Tensor::eye(label_vocabulary().len(), DType::F32, &Device::Cpu)
        .unwrap()
        .narrow(1, 0, 16)
        .unwrap();
    let cfg = TrainConfig {
        seed: 1,
        epochs: 3,
        batch: 4,
        learning_rate: 1e-3,
        weight_decay: 0.0,
        backbone_learning_rate: 1e-4,
        background_swap: 0.0,
        crop_patches: false,
    };
    let one_epoch = TrainConfig { epochs: 1, ..cfg };
    // Per epoch asked for: the steps its samples make and its first frame.
    let asked = std::sync::Mutex::new(Vec::new());
    let fresh = |epoch: usize| {
        let (f, c) = collect_samples(&library, &data(epoch), &model)?;
        asked
            .lock()
            .unwrap()
            .push((epoch, planned_steps(&f, &c, &one_epoch), f[0].rgb.clone()));
        Ok((f, c))
    };
    let steps = std::sync::Mutex::new(vec![0usize; 3]);
    train(
        &frames,
        &crops,
        Some(&fresh),
        &labels,
        &model,
        &cfg,
        &|epoch, _, _| steps.lock().unwrap()[epoch] += 1,
        &|_, _| Ok(()),
    )
    .unwrap();
    // Epoch 0 trains on the given samples, epochs 1 and 2 on new ones from other apartments: each epoch takes
    // exactly the steps of its own samples, and the new frames are not the first epoch's.
    let asked = asked.into_inner().unwrap();
    assert_eq!(asked.iter().map(|a| a.0).collect::<Vec<_>>(), vec![1, 2]);
    let steps = steps.into_inner().unwrap();
    assert_eq!(steps[0], planned_steps(&frames, &crops, &one_epoch));
    for (epoch, planned, first_frame) in &asked {
        assert_eq!(steps[*epoch], *planned, "epoch {epoch}");
        assert_ne!(
            *first_frame, frames[0].rgb,
            "epoch {epoch} shows the first epoch's apartment"
        );
    }
}

/// The backbone tests' fixture: the tiny asset folder (kept alive by the guard), EfficientNet-Lite0, a v3 config
/// with 32-d embeddings (fine-tuned from `tuned_from` if given) and the samples of one training walk.
fn backbone_fixture(
    tuned_from: Option<usize>,
) -> (
    tempfile::TempDir,
    std::sync::Arc<lernr::models::efficientnet_lite::EfficientNetLite>,
    HouseholdVlConfig,
    Vec<lernr::tasks::train::household::Sample>,
    Vec<lernr::tasks::train::household::Sample>,
) {
    use lernr::models::efficientnet_lite::{EfficientNetLite, DEFAULT_EFFICIENTNET_DIR};
    let (dir, library) = tiny_library();
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let net =
        std::sync::Arc::new(EfficientNetLite::load(&root.join(DEFAULT_EFFICIENTNET_DIR)).unwrap());
    let mut model = HouseholdVlConfig {
        embed_dim: 32,
        ..HouseholdVlConfig::efficientnet_lite0(16, None)
    };
    model.backbone.as_mut().unwrap().tuned_from_block = tuned_from;
    let data = DataConfig {
        split: Split::Train,
        first_seed: 1,
        scenes: 1,
        frames_per_scene: 40,
        frame_stride: 4,
        views_per_object: 1,
        recolour_prob: 0.0,
        furniture_stretch: 1.0,
        model_share: 1.0,
    };
    let (frames, crops) = collect_samples(&library, &data, &model).unwrap();
    (dir, net, model, frames, crops)
}

/// The v3 recipe on a tiny apartment: heads on the frozen EfficientNet-Lite0 (scripts/fetch-efficientnet.sh)
/// learn (the loss falls), a second run with the seed trains the same heads, the feature statistics become the
/// heads' standardisation and are not trained, and the saved heads load into a tower with identical outputs.
#[test]
fn head_training_on_the_frozen_backbone_lowers_the_loss_and_round_trips() {
    use lernr::models::household::BACKBONE_NORM_TENSORS;
    use lernr::tasks::train::household::train_heads;
    let (dir, net, model, frames, crops) = backbone_fixture(None);
    assert!(!crops.is_empty());
    let device = Device::Cpu;
    let labels = random_unit_labels(32, &device);
    let cfg = TrainConfig {
        seed: 5,
        epochs: 8,
        batch: 16,
        learning_rate: 3e-3,
        weight_decay: 1e-4,
        backbone_learning_rate: 1e-4,
        background_swap: 0.0,
        crop_patches: false,
    };
    let losses = std::sync::Mutex::new(Vec::new());
    let counted = std::sync::Mutex::new((0, 0));
    let (vm, tower) = train_heads(
        &frames,
        &crops,
        &labels,
        &model,
        &cfg,
        net.clone(),
        &|patches, crop_copies| *counted.lock().unwrap() = (patches, crop_copies),
        &|_, _, _, l| losses.lock().unwrap().push(l),
    )
    .unwrap();
    let (patches, crop_copies) = *counted.lock().unwrap();
    assert_retrains_the_same(&vm, (&frames, &crops, &labels), &model, &cfg, net.clone());
    let labelled: usize = frames
        .iter()
        .map(|f| f.patch_labels.iter().flatten().count())
        .sum();
    // Two copies of every frame (flipped copies keep the same number of labelled patches), four of every crop.
    assert_eq!(patches, 2 * labelled);
    assert_eq!(crop_copies, 4 * crops.len());
    let losses = losses.into_inner().unwrap();
    assert_eq!(losses.len(), cfg.epochs * patches.div_ceil(1024));
    let k = 2.min(losses.len() / 2);
    let first: f32 = losses[..k].iter().sum::<f32>() / k as f32;
    let last: f32 = losses[losses.len() - k..].iter().sum::<f32>() / k as f32;
    assert!(last < first, "loss {first} -> {last}");
    // Standardisation: the training features' statistics, not the 0 / 1 they start from (the tap block's
    // 112 features are a linear projection, the head convolution's 1280 after ReLU6: their means in [0, 6]).
    let data = vm.data().lock().unwrap();
    let mean: Vec<f32> = data[BACKBONE_NORM_TENSORS[0]]
        .as_tensor()
        .to_vec1()
        .unwrap();
    assert!(mean[112..].iter().all(|m| (-1e-3..=6.0).contains(m)));
    assert!(mean.iter().any(|m| m.abs() > 0.01));
    drop(data);
    let acc = evaluate(&tower, &frames, &crops, &labels).unwrap();
    assert!((0.0..=1.0).contains(&acc.patch));

    let path = dir.path().join("heads.safetensors");
    save(&vm, &path).unwrap();
    // SAFETY: read-only map of the file just written.
    let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&path], DType::F32, &device) }.unwrap();
    let loaded = HouseholdImageTower::new(vb, &model)
        .unwrap()
        .with_backbone(net);
    let x = Tensor::rand(0f32, 1.0, (2, 3, 128, 128), &device).unwrap();
    let (a, ga) = tower.forward_rgb_t(&x, false).unwrap();
    let (b, gb) = loaded.forward_rgb_t(&x, false).unwrap();
    let (diff, gdiff) = (max_abs_diff(a, b), max_abs_diff(ga, gb));
    assert!(
        diff == 0.0 && gdiff == 0.0,
        "trained and loaded heads differ: {diff} {gdiff}"
    );
}

/// Fine-tuning the backbone's top with the heads (`tuned_from_block`): the loss falls, the top's weights move
/// away from the pretrained ones, a second run with the seed trains the same weights, and the saved file — heads plus top, swapped into the pretrained network by
/// `apply_tuned_top` as `HouseholdVl::load` does — reproduces the trained tower exactly; without the swap the
/// outputs differ. A top that would change the tap block's features is refused.
#[test]
fn fine_tuning_the_backbone_top_trains_and_round_trips() {
    use lernr::models::household::{apply_tuned_top, TUNED_BACKBONE_PREFIX};
    use lernr::tasks::train::household::{train_heads, TUNED_FRAME_BATCH};
    let (dir, net, model, frames, crops) = backbone_fixture(Some(15));
    let device = Device::Cpu;
    let labels = random_unit_labels(32, &device);
    let cfg = TrainConfig {
        seed: 5,
        epochs: 6,
        batch: 16,
        learning_rate: 3e-3,
        weight_decay: 1e-4,
        backbone_learning_rate: 1e-3,
        background_swap: 0.0,
        crop_patches: false,
    };
    let losses = std::sync::Mutex::new(Vec::new());
    let (vm, tower) = train_heads(
        &frames,
        &crops,
        &labels,
        &model,
        &cfg,
        net.clone(),
        &|_, _| {},
        &|_, _, _, l| losses.lock().unwrap().push(l),
    )
    .unwrap();
    assert_retrains_the_same(&vm, (&frames, &crops, &labels), &model, &cfg, net.clone());
    let losses = losses.into_inner().unwrap();
    // An epoch is one pass over the frame copies (two per frame).
    assert_eq!(
        losses.len(),
        cfg.epochs * (2 * frames.len()).div_ceil(TUNED_FRAME_BATCH)
    );
    let k = 2.min(losses.len() / 2);
    let first: f32 = losses[..k].iter().sum::<f32>() / k as f32;
    let last: f32 = losses[losses.len() - k..].iter().sum::<f32>() / k as f32;
    assert!(last < first, "loss {first} -> {last}");
    {
        let data = vm.data().lock().unwrap();
        let moved = net.top_tensors(15).iter().any(|(name, _, start)| {
            let now: Vec<f32> = data[&format!("{TUNED_BACKBONE_PREFIX}.{name}")]
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            max_abs_diff(
                Tensor::new(now.as_slice(), &device).unwrap(),
                Tensor::new(start.as_slice(), &device).unwrap(),
            ) > 1e-4
        });
        assert!(moved, "the fine-tuned top kept its pretrained weights");
    }

    let path = dir.path().join("tuned.safetensors");
    save(&vm, &path).unwrap();
    // SAFETY: read-only map of the file just written.
    let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&path], DType::F32, &device) }.unwrap();
    let mut swapped = (*net).clone();
    apply_tuned_top(&mut swapped, model.backbone.as_ref().unwrap(), &vb, &path).unwrap();
    let heads = HouseholdImageTower::new(vb, &model).unwrap();
    let loaded = heads.clone().with_backbone(std::sync::Arc::new(swapped));
    let pretrained = heads.with_backbone(net.clone());
    let x = Tensor::rand(0f32, 1.0, (2, 3, 128, 128), &device).unwrap();
    let (a, ga) = tower.forward_rgb_t(&x, false).unwrap();
    let (b, gb) = loaded.forward_rgb_t(&x, false).unwrap();
    assert_eq!(
        (max_abs_diff(a.clone(), b), max_abs_diff(ga.clone(), gb)),
        (0.0, 0.0)
    );
    let (c, _) = pretrained.forward_rgb_t(&x, false).unwrap();
    assert!(
        max_abs_diff(a, c) > 1e-4,
        "the fine-tuned top made no difference"
    );

    // Tuning blocks at or before the tap would change the features the heads were built around.
    let mut early = model.clone();
    let b = early.backbone.as_mut().unwrap();
    b.tap_block = 13;
    b.tuned_from_block = Some(12);
    let refused = train_heads(
        &frames,
        &crops,
        &labels,
        &early,
        &cfg,
        net,
        &|_, _| {},
        &|_, _, _, _| {},
    );
    assert!(matches!(refused, Err(lernr::Error::Config(m)) if m.contains("tap block")));
}
