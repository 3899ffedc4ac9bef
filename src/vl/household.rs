//! lernr's household vision-language model as a backend: the trained image tower
//! ([`crate::models::household`]) for pictures and frozen all-MiniLM-L6-v2 ([`crate::models::minilm`]) for texts.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;

use super::imagenet::{blend_rows, blend_rows_each, gated_weights, BridgeSource, ImagenetBridge};
use super::{
    max_label_probability, DenseFeatures, PatchWeighting, ScoreMode, VisionLanguage, VlIdentity,
    VlMode,
};
use crate::core::error::{Error, Result};
use crate::core::image::resize_bilinear;
use crate::kernels::normalize_pixels;
use crate::models::household::{
    apply_tuned_top, load_backbone, query_prompt, FastTower, HouseholdImageTower,
    HouseholdVlConfig, HOUSEHOLD_LOGIT_SCALE, HOUSEHOLD_NEGATIVES,
};
use crate::models::minilm::MiniLmTextTower;

/// lernr's household vision-language model as a [`VisionLanguage`] backend: the trained image tower for
/// pictures (dense 8 × 8 patch features and a global embedding from one pass) and frozen all-MiniLM-L6-v2 for
/// texts. A stand-in for CLIP that is trained on simulated apartments only — optionally blended with the
/// training-free ImageNet bridge ([`crate::vl::imagenet`]) on the same backbone pass, which knows real
/// photographs.
pub struct HouseholdVl {
    pub tower: HouseholdImageTower,
    pub text: MiniLmTextTower,
    fast: FastTower,
    identity: VlIdentity,
    /// The ImageNet bridge and its weight in the blend, if one is on.
    bridge: Option<ImagenetBridge>,
    /// Text embeddings of the labels the heads were trained on ([`crate::core::labels::label_prompts`]),
    /// computed on first use by [`VisionLanguage::patch_confidences`].
    labels: std::sync::OnceLock<Vec<Vec<f32>>>,
}

impl HouseholdVl {
    /// Loads `dir/image_tower.safetensors` + `dir/config.json` and MiniLM from `minilm_dir`: the trained heads
    /// alone.
    pub fn load(dir: &Path, minilm_dir: &Path) -> Result<Self> {
        Self::load_with_bridge(dir, minilm_dir, None)
    }

    /// [`Self::load`], blended with the ImageNet bridge where `bridge` asks for a weight above 0 (the bridge
    /// needs a backbone tower, v3 or later).
    pub fn load_with_bridge(
        dir: &Path,
        minilm_dir: &Path,
        bridge: Option<&BridgeSource>,
    ) -> Result<Self> {
        if let Some(b) = bridge {
            b.validate()?;
        }
        let bridge = bridge.filter(|b| b.weight > 0.0);
        let weights = dir.join("image_tower.safetensors");
        if !weights.is_file() {
            return Err(Error::Weights {
                path: weights,
                msg: "file not found (the household model ships in models/household-vl; `lernr train-vl` \
                      rebuilds it)"
                    .into(),
            });
        }
        let config = HouseholdVlConfig::from_json_file(&dir.join("config.json"))?;
        let vb = crate::models::weights::mmap_var_builder(&weights)?;
        let mut tower =
            HouseholdImageTower::new(vb.clone(), &config).map_err(|e| Error::Weights {
                path: weights.clone(),
                msg: format!("not a household image tower of this configuration: {e}"),
            })?;
        let mut bridged = None;
        if let Some(backbone) = &config.backbone {
            let mut net = load_backbone(dir, backbone)?;
            if let Some(source) = bridge {
                let pretrained = Arc::new(net.clone());
                bridged = Some(ImagenetBridge::new(
                    pretrained,
                    backbone.tuned_from_block,
                    source,
                )?);
            }
            apply_tuned_top(&mut net, backbone, &vb, &weights)?;
            tower = tower.with_backbone(Arc::new(net));
        } else if bridge.is_some() {
            return Err(Error::Config(format!(
                "the ImageNet bridge reads a backbone's classifier, and the household model in {} has none \
                 (it is the from-scratch CNN): use a backbone tower or --bridge 0",
                dir.display()
            )));
        }
        let text = MiniLmTextTower::load(minilm_dir)?;
        Self::from_parts(tower, text, weights)?.with_bridge(bridged)
    }

    /// The same model blended with `bridge` (or without one), its identity recording it.
    pub fn with_bridge(mut self, bridge: Option<ImagenetBridge>) -> Result<Self> {
        if bridge.is_some() && self.tower.config.backbone.is_none() {
            return Err(Error::Config(
                "the ImageNet bridge needs a backbone tower".into(),
            ));
        }
        self.identity.bridge = bridge.as_ref().map(|b| b.identity().clone());
        self.bridge = bridge;
        Ok(self)
    }

    /// The bridge's weight for each of `patches` (the heads' own unit rows) and for the global embedding
    /// ([`BridgeSource::weights`]; the heads' confidences only with a gate).
    fn bridge_weights(&self, bridge: &ImagenetBridge, patches: &[f32]) -> Result<(Vec<f32>, f32)> {
        let id = bridge.identity();
        let confidences = if id.gate.is_some() {
            max_label_probability(patches, self.label_embeddings()?, HOUSEHOLD_LOGIT_SCALE)
        } else {
            vec![1.0; patches.len() / self.tower.config.embed_dim.max(1)]
        };
        Ok(gated_weights(id.weight, id.gate, &confidences))
    }

    /// Text embeddings of the labels the heads were trained on, computed on first use.
    fn label_embeddings(&self) -> Result<&[Vec<f32>]> {
        if let Some(l) = self.labels.get() {
            return Ok(l);
        }
        let prompts = crate::core::labels::label_prompts();
        let refs: Vec<&str> = prompts.iter().map(String::as_str).collect();
        let embedded = self.text.embed_texts(&refs)?;
        Ok(self.labels.get_or_init(|| embedded))
    }

    /// The ImageNet bridge, if one is blended in.
    pub fn bridge(&self) -> Option<&ImagenetBridge> {
        self.bridge.as_ref()
    }

    /// A backend from loaded parts; `weights` names the image tower's file (hashed for the identity).
    pub fn from_parts(
        tower: HouseholdImageTower,
        text: MiniLmTextTower,
        weights: PathBuf,
    ) -> Result<Self> {
        let identity = VlIdentity {
            backend: "household".into(),
            sha256: crate::core::fsutil::sha256_file(&weights)?,
            weights,
            dim: tower.config.embed_dim,
            config_sha256: Some(tower.config.sha256()?),
            bridge: None,
        };
        let fast = FastTower::new(&tower)?;
        Ok(Self {
            tower,
            text,
            fast,
            identity,
            bridge: None,
            labels: std::sync::OnceLock::new(),
        })
    }

    /// Unit-norm `(dense, global)` of frames `[3, H, W]` in [0, 1] (resized to the tower's input), blended
    /// with the bridge where one is on.
    pub fn embed_frames_both(
        &self,
        frames: &[&[f32]],
        height: usize,
        width: usize,
    ) -> Result<(Vec<DenseFeatures>, Vec<Vec<f32>>)> {
        self.embed_frames_with(frames, height, width, self.bridge.as_ref())
    }

    /// [`Self::embed_frames_both`] blended with `bridge` (or not).
    fn embed_frames_with(
        &self,
        frames: &[&[f32]],
        height: usize,
        width: usize,
        bridge: Option<&ImagenetBridge>,
    ) -> Result<(Vec<DenseFeatures>, Vec<Vec<f32>>)> {
        let s = self.tower.config.image_size;
        for (i, f) in frames.iter().enumerate() {
            if f.len() != 3 * height * width {
                return Err(Error::Input(format!(
                    "frame {i} has {} values, expected 3 × {height} × {width}",
                    f.len()
                )));
            }
        }
        let (g, d) = (self.tower.config.grid(), self.tower.config.embed_dim);
        let embed_one = |f: &&[f32], threads: usize, bridge_threads: usize| {
            let resized;
            let px: &[f32] = if height == s && width == s {
                f
            } else {
                resized = resize_bilinear(f, 3, height, width, s, s);
                &resized
            };
            let keep = bridge.and_then(ImagenetBridge::keep_block);
            let (mut patches, mut global, taps) =
                self.fast
                    .forward_frame_with_taps(&self.tower.config, px, threads, keep);
            // Unit norm per patch row and for the global vector (each a [C = d, N = 1] buffer).
            patches
                .chunks_mut(d)
                .for_each(|row| normalize_pixels(row, 1));
            normalize_pixels(&mut global, 1);
            if let (Some(bridge), Some(taps)) = (bridge, &taps) {
                let (dense, whole) = bridge.embed(&self.text, taps, g, g, bridge_threads)?;
                let (per_patch, global_weight) = self.bridge_weights(bridge, &patches)?;
                blend_rows_each(&mut patches, &dense, &per_patch, d);
                blend_rows(&mut global, &whole, global_weight, d);
            }
            Ok((
                DenseFeatures {
                    grid_h: g,
                    grid_w: g,
                    dim: d,
                    data: patches,
                },
                global,
            ))
        };
        // Frames in parallel, or one frame with parallel GEMMs — for the from-scratch CNN; the backbone's
        // many small layers run faster on one thread than split (examples/vl_speed medians: 5.2 against 7.1 ms
        // on 2 cores; splitting only layers above 2M or 8M multiply-adds: 9.1 and 7.1 ms).
        let single_frame_threads = if self.tower.config.backbone.is_some() {
            1
        } else {
            rayon::current_num_threads()
        };
        let out: Vec<(DenseFeatures, Vec<f32>)> = if frames.len() == 1 {
            // The bridge's larger products (its blocks, the 1,000-class classifier) do gain from splitting.
            vec![embed_one(
                &frames[0],
                single_frame_threads,
                rayon::current_num_threads(),
            )?]
        } else {
            frames
                .par_iter()
                .map(|f| embed_one(f, 1, 1))
                .collect::<Result<_>>()?
        };
        Ok(out.into_iter().unzip())
    }
}

impl VisionLanguage for HouseholdVl {
    fn dim(&self) -> usize {
        self.tower.config.embed_dim
    }

    fn identity(&self) -> &VlIdentity {
        &self.identity
    }

    fn logit_scale(&self) -> f32 {
        HOUSEHOLD_LOGIT_SCALE
    }

    /// The building surfaces it was trained on: Le-RNR-Map's "stuff, things, objects, textures" mean little
    /// to a model that never saw those words (10 eval apartments, dense, v2 weights: success 0.45 → 0.51, DTS
    /// 2.15 → 1.82 m).
    fn default_negatives(&self) -> Vec<String> {
        HOUSEHOLD_NEGATIVES.iter().map(|s| s.to_string()).collect()
    }

    /// The from-scratch CNN (v2): the joint softmax with the surfaces as negatives. The backbone towers (v3):
    /// plain cosine — their patch embeddings rank objects better alone than against floor, wall and ceiling
    /// (10 eval apartments, `lernr eval --scenes 10 --seed 7000`: success 0.51 → 0.67, DTS 1.78 → 1.27 m).
    fn default_text_score(&self) -> ScoreMode {
        if self.tower.config.backbone.is_some() {
            ScoreMode::Cosine
        } else {
            ScoreMode::Joint
        }
    }

    fn embed_frames(
        &self,
        frames: &[&[f32]],
        height: usize,
        width: usize,
    ) -> Result<Vec<Vec<f32>>> {
        Ok(self.embed_frames_both(frames, height, width)?.1)
    }

    /// The heads' global embedding at the tower's input size; with the bridge on, blended with the bridge's
    /// embedding of the picture at [`super::imagenet::BRIDGE_PICTURE_SIZE`] (the classifier's own size: on
    /// the fixture photographs it reads the 128 px frames worse, `coffee.png` as a coffeepot).
    fn embed_images(&self, images: &[image::RgbImage]) -> Result<Vec<Vec<f32>>> {
        let resized = |s: usize| -> Vec<Vec<f32>> {
            images
                .iter()
                .map(|im| crate::core::image::square_rgb(im, s))
                .collect()
        };
        let s = self.tower.config.image_size;
        let pixels = resized(s);
        let refs: Vec<&[f32]> = pixels.iter().map(Vec::as_slice).collect();
        let (dense, mut globals) = self.embed_frames_with(&refs, s, s, None)?;
        if let Some(bridge) = &self.bridge {
            let d = self.tower.config.embed_dim;
            for ((global, px), patches) in globals
                .iter_mut()
                .zip(resized(super::imagenet::BRIDGE_PICTURE_SIZE))
                .zip(&dense)
            {
                let picture = bridge.embed_picture(&self.text, &px)?;
                let (_, w) = self.bridge_weights(bridge, &patches.data)?;
                blend_rows(global, &picture, w, d);
            }
        }
        Ok(globals)
    }

    fn embed_texts(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>> {
        if let Some(i) = texts.iter().position(|t| t.trim().is_empty()) {
            return Err(Error::Input(format!("text {i} is empty")));
        }
        let prompts: Vec<String> = texts.iter().map(|t| query_prompt(t)).collect();
        let refs: Vec<&str> = prompts.iter().map(String::as_str).collect();
        self.text.embed_texts(&refs)
    }

    fn dense_frames(
        &self,
        frames: &[&[f32]],
        height: usize,
        width: usize,
    ) -> Result<Vec<DenseFeatures>> {
        Ok(self.embed_frames_both(frames, height, width)?.0)
    }

    /// Dense: its patch embeddings find objects on maps far better than its global ones splatted per frame
    /// (10 eval apartments, v5, `lernr eval --seed 7000`: success 0.72 against 0.50).
    fn default_vl_mode(&self) -> VlMode {
        VlMode::Dense
    }

    /// The backbone towers (v3 and later): confidence-weighted (10 eval apartments, v5, `lernr eval --seed
    /// 7000`: success 0.720 → 0.726, DTS 0.99 → 0.90 m; `--seed 8000`: 0.692 → 0.698, 1.14 → 1.13 m). The
    /// from-scratch CNN (v2, not measured with it): uniform.
    fn patch_weighting(&self) -> PatchWeighting {
        if self.tower.config.backbone.is_some() {
            PatchWeighting::Confidence
        } else {
            PatchWeighting::Uniform
        }
    }

    /// How sure the heads are of each patch: the probability of its most likely training label (the 20 object
    /// classes and the three surfaces, as the heads were trained: "a chair", "the floor") under the softmax of
    /// `HOUSEHOLD_LOGIT_SCALE` · cosine (`max_label_probability`), for the backbone towers; 1 for v2.
    fn patch_confidences(&self, dense: &DenseFeatures) -> Result<Vec<f32>> {
        if self.patch_weighting() == PatchWeighting::Uniform {
            return Ok(vec![1.0; dense.grid_h * dense.grid_w]);
        }
        Ok(max_label_probability(
            &dense.data,
            self.label_embeddings()?,
            HOUSEHOLD_LOGIT_SCALE,
        ))
    }
}
