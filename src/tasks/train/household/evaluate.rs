//! Accuracy on held-out samples, and saving the trained variables.

use candle_core::{Tensor, D};
use candle_nn::VarMap;

#[allow(unused_imports)]
use super::*;
use crate::core::error::{Error, Result};
use crate::models::household::HouseholdImageTower;
use crate::sim::classes::ObjectClass;
use crate::sim::dataset::label_vocabulary;

/// Accuracy figures on a sample set.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Accuracy {
    /// Top-1 of object crops over the object classes.
    pub crop_top1: f64,
    /// Argmax label of labelled patches (objects and surfaces).
    pub patch: f64,
    /// Argmax label of patches whose ground truth is an object class.
    pub object_patch: f64,
    /// Per object class: (crop correct, crop total, patch correct, patch total).
    pub per_class: Vec<(String, usize, usize, usize, usize)>,
    /// Crop confusion counts, `[true class][predicted class]` over [`ObjectClass::ALL`].
    pub crop_confusion: Vec<Vec<usize>>,
}

/// Zero-shot accuracy against label embeddings (`labels` may come from other words than training's).
pub fn evaluate(
    tower: &HouseholdImageTower,
    frames: &[Sample],
    crops: &[Sample],
    labels: &Tensor,
) -> Result<Accuracy> {
    let size = tower.config.image_size;
    let n_classes = ObjectClass::ALL.len();
    let mut per = vec![(0usize, 0usize, 0usize, 0usize); labels.dim(0)?];
    let mut confusion = vec![vec![0usize; n_classes]; n_classes];
    let device = labels.device().clone();
    for chunk in frames.chunks(32) {
        let px: Vec<f32> = chunk.iter().flat_map(|s| s.rgb.iter().copied()).collect();
        let x = Tensor::from_vec(px, (chunk.len(), 3, size, size), &device)?;
        let (patch_logits, _) = logits(tower, &x, labels, false)?;
        let pred: Vec<u32> = patch_logits.argmax(D::Minus1)?.to_vec1()?;
        let g2 = tower.config.grid() * tower.config.grid();
        for (b, s) in chunk.iter().enumerate() {
            for (k, l) in s.patch_labels.iter().enumerate() {
                if let Some(l) = l {
                    per[*l as usize].3 += 1;
                    per[*l as usize].2 += (pred[b * g2 + k] == *l as u32) as usize;
                }
            }
        }
    }
    for chunk in crops.chunks(32) {
        let px: Vec<f32> = chunk.iter().flat_map(|s| s.rgb.iter().copied()).collect();
        let x = Tensor::from_vec(px, (chunk.len(), 3, size, size), &device)?;
        let (_, global_logits) = logits(tower, &x, labels, false)?;
        let pred: Vec<u32> = global_logits.argmax(D::Minus1)?.to_vec1()?;
        for (s, p) in chunk.iter().zip(pred) {
            if let Some(c) = s.class {
                per[c as usize].1 += 1;
                per[c as usize].0 += (p == c as u32) as usize;
                confusion[c as usize][p as usize] += 1;
            }
        }
    }
    let (cc, ct, pc, pt) = per.iter().fold((0, 0, 0, 0), |a, p| {
        (a.0 + p.0, a.1 + p.1, a.2 + p.2, a.3 + p.3)
    });
    let (oc, ot) = per[..n_classes]
        .iter()
        .fold((0, 0), |a, p| (a.0 + p.2, a.1 + p.3));
    let vocab = label_vocabulary();
    Ok(Accuracy {
        crop_top1: cc as f64 / ct.max(1) as f64,
        patch: pc as f64 / pt.max(1) as f64,
        object_patch: oc as f64 / ot.max(1) as f64,
        per_class: per
            .iter()
            .enumerate()
            .take(n_classes + 3)
            .map(|(i, p)| (vocab[i].clone(), p.0, p.1, p.2, p.3))
            .collect(),
        crop_confusion: confusion,
    })
}

/// Every variable of `vm` by name, in name order, as values: two trainings compare equal exactly when they
/// trained the same weights.
pub fn variable_values(vm: &VarMap) -> Result<Vec<(String, Vec<f32>)>> {
    let data = vm
        .data()
        .lock()
        .map_err(|_| Error::Training("the variables' lock is poisoned".into()))?;
    let mut all = data
        .iter()
        .map(|(k, v)| Ok((k.clone(), v.flatten_all()?.to_vec1()?)))
        .collect::<Result<Vec<(String, Vec<f32>)>>>()?;
    all.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(all)
}

/// Saves the trained tower's variables as safetensors, atomically ([`crate::core::fsutil::write_atomic`]: a crash
/// never leaves a half-written file, and the file gets the usual permissions, not a temporary file's 0600).
pub fn save(vm: &VarMap, path: &std::path::Path) -> Result<()> {
    let data = vm
        .data()
        .lock()
        .map_err(|_| Error::Training("the variables' lock is poisoned".into()))?;
    let bytes = safetensors::serialize(data.iter().map(|(k, v)| (k, v.as_tensor())), None)
        .map_err(|e| Error::Weights {
            path: path.into(),
            msg: format!("cannot serialise the weights: {e}"),
        })?;
    crate::core::fsutil::write_atomic(path, &bytes)
}
