//! The vision-language interface the map and the queries use, and its CLIP implementation.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::core::error::{Error, Result};
pub mod clip;
pub mod household;
pub mod imagenet;

pub use clip::ClipVl;
pub use household::HouseholdVl;

/// Le-RNR-Map's default negative prompts.
pub const DEFAULT_NEGATIVES: &str = "stuff, things, objects, textures";
/// Weight of the ImageNet bridge in the household model's embeddings when none is asked for
/// ([`imagenet::BridgeSource::weight`]: 0 the trained heads alone, 1 the bridge alone): 0, because on the
/// simulated validation apartments every blend lost to the heads alone (`lernr eval --scenes 10 --seed 8000`:
/// success / DTS 0.751 / 0.82 m alone, 0.718 / 0.92 m at 0.25, 0.667 / 1.09 m at 0.5, 0.429 / 2.07 m for the
/// bridge alone). Real photographs want 1 (docs/imagenet-bridge.md).
pub const DEFAULT_BRIDGE_WEIGHT: f32 = 0.0;
/// Inverse temperature of the joint softmax (Le-RNR-Map).
pub const JOINT_SCALE: f32 = 100.0;

/// How cell scores are computed from similarities.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ScoreMode {
    Joint,
    Pairwise,
    Cosine,
}

/// How vision-language codes enter the map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VlMode {
    /// Le-RNR-Map's method: one embedding per frame, splatted into every cell the frame's depth points hit,
    /// weighted by the number of points.
    Global,
    /// Each latent pixel's dense (patch) feature, bilinearly upsampled from the patch grid and re-normalised,
    /// splatted like the RNR latents: a cell holds what was seen there.
    Dense,
}

/// Which model produced vision-language codes, recorded in map metadata; querying a map with another model
/// is refused.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct VlIdentity {
    /// Backend name (`clip`, …).
    pub backend: String,
    /// Where the weights were read from.
    pub weights: PathBuf,
    /// SHA-256 of the weights file.
    pub sha256: String,
    /// Embedding size.
    pub dim: usize,
    /// SHA-256 of the architecture settings that change the embeddings without changing the weights file (the
    /// household model's canonical `config.json`), where the backend has any. Maps written before it was
    /// recorded have none; the check then falls back to the weights alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config_sha256: Option<String>,
    /// The ImageNet bridge blended into the household model's embeddings, if one was
    /// ([`imagenet::BridgeIdentity`]); none: the trained heads alone (and every map written before the bridge).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bridge: Option<imagenet::BridgeIdentity>,
}

impl VlIdentity {
    /// Checks that `model` is the vision-language model that made codes of this identity (a map's), so that
    /// its embeddings can be compared with them or merged into them: same backend, same weights file (sha256),
    /// and the same architecture config where both record one. `action` says what the user does with the
    /// model that built the map ("query", "extend the map").
    pub fn check_model(&self, model: &VlIdentity, action: &str) -> Result<()> {
        let (have, want) = (self, model);
        let short = |h: &str| h.get(..12).unwrap_or(h).to_string();
        let configs_differ = matches!(
            (&have.config_sha256, &want.config_sha256),
            (Some(a), Some(b)) if a != b
        );
        if configs_differ && have.backend == want.backend && have.sha256 == want.sha256 {
            return Err(Error::ModelMismatch(format!(
                "the map's vision-language codes come from the same {} weights ({}) with another architecture \
                 config (config sha256 {} vs {}): {action} with the config that built the map",
                want.backend,
                want.weights.display(),
                have.config_sha256.as_deref().map_or(String::new(), short),
                want.config_sha256.as_deref().map_or(String::new(), short),
            )));
        }
        if have.backend == want.backend && have.sha256 == want.sha256 && have.bridge != want.bridge
        {
            let describe = |b: &Option<imagenet::BridgeIdentity>| {
                match b {
                None => "the trained heads alone (--bridge 0)".to_string(),
                Some(b) => format!(
                    "the heads blended with the ImageNet bridge at weight {} (--bridge {}{}; class names \
                     sha256 {}, temperatures {} / {})",
                    b.weight,
                    b.weight,
                    b.gate
                        .map_or(String::new(), |g| format!(" --bridge-gate {g}")),
                    short(&b.labels_sha256),
                    b.dense_temperature,
                    b.global_temperature
                ),
            }
            };
            return Err(Error::ModelMismatch(format!(
                "the map's vision-language codes come from {}, the model given is {}: {action} with the \
                 bridge setting that built the map",
                describe(&have.bridge),
                describe(&want.bridge)
            )));
        }
        if have.backend != want.backend || have.sha256 != want.sha256 {
            return Err(Error::ModelMismatch(format!(
                "the map's vision-language codes come from {} {} (sha256 {}), the model given is {} {} \
                 (sha256 {}): {action} with the model that built the map",
                have.backend,
                have.weights.display(),
                short(&have.sha256),
                want.backend,
                want.weights.display(),
                short(&want.sha256)
            )));
        }
        Ok(())
    }
}

/// Dense per-patch features of one image: `[grid_h, grid_w, dim]`, rows unit-norm.
#[derive(Debug, Clone)]
pub struct DenseFeatures {
    pub grid_h: usize,
    pub grid_w: usize,
    pub dim: usize,
    pub data: Vec<f32>,
}

/// How a map weighs the dense patches fused into a cell (recorded in map metadata).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PatchWeighting {
    /// Every patch counts the same: a cell holds the plain mean (CLIP, Le-RNR-Map; maps written before the
    /// weighting was recorded).
    #[default]
    Uniform,
    /// Each patch counts by the model's confidence in it ([`VisionLanguage::patch_confidences`]): a cell is
    /// the confidence-weighted mean, so glimpses the model cannot tell apart (far, oblique, half an object)
    /// weigh less than clear views.
    Confidence,
}

/// A model that embeds images and texts into one space. Every embedding it returns is L2-normalised.
pub trait VisionLanguage: Send + Sync {
    /// Embedding size.
    fn dim(&self) -> usize;
    /// Identity for map metadata.
    fn identity(&self) -> &VlIdentity;
    /// Negative prompts of queries when none are given (Le-RNR-Map's for CLIP by default).
    fn default_negatives(&self) -> Vec<String> {
        crate::core::text::split_list(DEFAULT_NEGATIVES)
    }
    /// How text queries score map cells when none is asked for (Le-RNR-Map's joint softmax by default).
    fn default_text_score(&self) -> ScoreMode {
        ScoreMode::Joint
    }
    /// Inverse temperature of softmaxes over its cosine similarities (CLIP's 100 by default).
    fn logit_scale(&self) -> f32 {
        JOINT_SCALE
    }
    /// Global embeddings of RGB frames (`[3, H, W]` in [0, 1], all of one size), one per frame.
    fn embed_frames(&self, frames: &[&[f32]], height: usize, width: usize)
        -> Result<Vec<Vec<f32>>>;
    /// Global embedding of a picture (a query image).
    fn embed_image(&self, image: &image::RgbImage) -> Result<Vec<f32>> {
        Ok(self.embed_images(std::slice::from_ref(image))?.remove(0))
    }
    /// Global embeddings of pictures, batched where the model can.
    fn embed_images(&self, images: &[image::RgbImage]) -> Result<Vec<Vec<f32>>>;
    /// Text embeddings, one per text.
    fn embed_texts(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>>;
    /// Dense per-patch features of each frame.
    fn dense_frames(
        &self,
        frames: &[&[f32]],
        height: usize,
        width: usize,
    ) -> Result<Vec<DenseFeatures>>;
    /// How `lernr build` fuses this model's codes when no mode is asked for: Le-RNR-Map's global embeddings
    /// by default.
    fn default_vl_mode(&self) -> VlMode {
        VlMode::Global
    }
    /// How maps built with this model weigh its dense patches (uniformly by default).
    fn patch_weighting(&self) -> PatchWeighting {
        PatchWeighting::Uniform
    }
    /// Weight of each patch of `dense` (row-major over its grid) in map fusion, in (0, 1]: the model's
    /// confidence where [`VisionLanguage::patch_weighting`] is [`PatchWeighting::Confidence`], else 1.
    fn patch_confidences(&self, dense: &DenseFeatures) -> Result<Vec<f32>> {
        Ok(vec![1.0; dense.grid_h * dense.grid_w])
    }
}

/// The probability of the most likely of `labels` (unit-norm text embeddings) for each unit-norm row of
/// `patches` (`[n, D]`), under the softmax of `scale` · cosine over the labels (at least one): in
/// [1 / labels, 1], near 1 where a patch matches one label far better than the others.
pub(crate) fn max_label_probability(patches: &[f32], labels: &[Vec<f32>], scale: f32) -> Vec<f32> {
    let d = labels.first().map_or(1, Vec::len);
    patches
        .chunks_exact(d)
        .map(|patch| {
            let logits: Vec<f32> = labels
                .iter()
                .map(|t| scale * t.iter().zip(patch).map(|(a, b)| a * b).sum::<f32>())
                .collect();
            let max = logits.iter().fold(f32::NEG_INFINITY, |m, &l| m.max(l));
            1.0 / logits.iter().map(|&l| (l - max).exp()).sum::<f32>()
        })
        .collect()
}

/// Where to load a [`VisionLanguage`] backend from.
#[derive(Debug, Clone)]
pub enum VlSource {
    /// lernr's household model: the trained image tower's folder and the MiniLM folder, and the ImageNet
    /// bridge blended in (none or weight 0: the trained heads alone).
    Household {
        dir: PathBuf,
        minilm_dir: PathBuf,
        bridge: Option<imagenet::BridgeSource>,
    },
    /// CLIP (Hugging Face CLIPModel layout), with an optional tokenizer file and dense input side.
    Clip {
        dir: PathBuf,
        tokenizer: Option<PathBuf>,
        dense_size: Option<usize>,
    },
}

impl VlSource {
    /// The household model from its default folders ([`crate::models::household::DEFAULT_HOUSEHOLD_DIR`],
    /// [`crate::models::minilm::DEFAULT_MINILM_DIR`], [`imagenet::DEFAULT_IMAGENET_LABELS_DIR`]) with the
    /// shipped blend ([`DEFAULT_BRIDGE_WEIGHT`]).
    pub fn household_default() -> Self {
        Self::household_with_bridge(DEFAULT_BRIDGE_WEIGHT)
    }

    /// The household model from its default folders, blended with the ImageNet bridge at `weight` (1: the
    /// bridge alone, what real photographs and recordings want without CLIP; docs/imagenet-bridge.md).
    pub fn household_with_bridge(weight: f32) -> Self {
        VlSource::Household {
            dir: crate::models::household::DEFAULT_HOUSEHOLD_DIR.into(),
            minilm_dir: crate::models::minilm::DEFAULT_MINILM_DIR.into(),
            bridge: Some(imagenet::BridgeSource::with_weight(weight)),
        }
    }

    /// Backend name as recorded in [`VlIdentity::backend`].
    pub fn backend(&self) -> &'static str {
        match self {
            VlSource::Household { .. } => "household",
            VlSource::Clip { .. } => "clip",
        }
    }

    /// Loads the backend. CLIP's tokenizer: the given file, else `dir/tokenizer.json`, else
    /// `models/clip/tokenizer.json`.
    pub fn load(&self) -> Result<Box<dyn VisionLanguage>> {
        Ok(match self {
            VlSource::Household {
                dir,
                minilm_dir,
                bridge,
            } => Box::new(household::HouseholdVl::load_with_bridge(
                dir,
                minilm_dir,
                bridge.as_ref(),
            )?),
            VlSource::Clip {
                dir,
                tokenizer,
                dense_size,
            } => {
                let fallback = Path::new("models/clip/tokenizer.json");
                let tokenizer = match tokenizer {
                    Some(t) => Some(t.clone()),
                    None if !dir.join("tokenizer.json").is_file() && fallback.is_file() => {
                        Some(fallback.to_path_buf())
                    }
                    None => None,
                };
                Box::new(ClipVl::load(dir, tokenizer.as_deref(), *dense_size)?)
            }
        })
    }

    /// The source that built a map with `identity`: `preferred` if given (it must be of the same backend;
    /// the hashes are checked when querying), else the recorded weights' folder. Errors for another or an
    /// unknown backend.
    pub fn for_identity(identity: &VlIdentity, preferred: Option<&VlSource>) -> Result<Self> {
        if let Some(p) = preferred {
            if p.backend() == identity.backend {
                return Ok(p.clone());
            }
            return Err(Error::ModelMismatch(format!(
                "the map's vision-language codes come from the {} backend ({}), not {}: query with the model \
                 that built the map",
                identity.backend,
                identity.weights.display(),
                p.backend()
            )));
        }
        let dir = identity
            .weights
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        match identity.backend.as_str() {
            "household" => Ok(VlSource::Household {
                dir,
                minilm_dir: crate::models::minilm::DEFAULT_MINILM_DIR.into(),
                bridge: identity.bridge.as_ref().map(|b| imagenet::BridgeSource {
                    dense_temperature: b.dense_temperature,
                    gate: b.gate,
                    ..imagenet::BridgeSource::with_weight(b.weight)
                }),
            }),
            "clip" => Ok(VlSource::Clip {
                dir,
                tokenizer: None,
                dense_size: None,
            }),
            other => Err(Error::ModelMismatch(format!(
                "the map was built with an unknown vision-language backend '{other}'"
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{imagenet::BridgeIdentity, max_label_probability, VlIdentity};

    fn household(bridge: Option<f32>) -> VlIdentity {
        VlIdentity {
            backend: "household".into(),
            weights: "models/household-vl/image_tower.safetensors".into(),
            sha256: "ab".repeat(32),
            dim: 384,
            config_sha256: Some("cd".repeat(32)),
            bridge: bridge.map(|weight| BridgeIdentity {
                weight,
                labels_sha256: "ef".repeat(32),
                dense_temperature: 1.0,
                global_temperature: 1.0,
                gate: None,
            }),
        }
    }

    /// A map's codes made with the bridge blended in are compared only with the same blend; the heads alone
    /// (and every map written before the bridge: no record) are the same as weight 0.
    #[test]
    fn bridge_settings_must_match_the_map() {
        household(Some(0.5))
            .check_model(&household(Some(0.5)), "query")
            .unwrap();
        household(None)
            .check_model(&household(None), "query")
            .unwrap();
        let err = household(Some(0.5))
            .check_model(&household(None), "query")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("weight 0.5 (--bridge 0.5") && err.contains("heads alone (--bridge 0)"),
            "{err}"
        );
        let err = household(Some(0.5))
            .check_model(&household(Some(1.0)), "extend the map")
            .unwrap_err()
            .to_string();
        assert!(err.contains("extend the map"), "{err}");
        // Old maps' JSON (no `bridge` field) read as the heads alone.
        let old = r#"{"backend":"household","weights":"w","sha256":"s","dim":384}"#;
        let id: VlIdentity = serde_json::from_str(old).unwrap();
        assert_eq!(id.bridge, None);
    }

    #[test]
    fn max_label_probability_by_hand() {
        // Two orthogonal labels at scale 20: a patch on one of them, one half way between, one on neither.
        let labels = vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0]];
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let patches = [1.0, 0.0, 0.0, h, h, 0.0, 0.0, 0.0, 1.0];
        let p = max_label_probability(&patches, &labels, 20.0);
        assert!(
            (p[0] - 1.0 / (1.0 + (-20.0f32).exp())).abs() < 1e-7,
            "{p:?}"
        );
        assert!((p[1] - 0.5).abs() < 1e-6, "{p:?}");
        assert!((p[2] - 0.5).abs() < 1e-6, "{p:?}");
        // A patch leaning towards the second label: e^(20·0.8) / (e^(20·0.8) + e^(20·0.6)).
        let p = max_label_probability(&[0.6, 0.8, 0.0], &labels, 20.0);
        assert!((p[0] - 1.0 / (1.0 + (-4.0f32).exp())).abs() < 1e-6, "{p:?}");
    }
}
