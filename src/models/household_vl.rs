//! The image tower of lernr's household vision-language model: a small CNN mapping an RGB frame to a grid of
//! patch embeddings and a global embedding in the all-MiniLM-L6-v2 text space (384-d), so words and pictures
//! can be compared. Inference side (candle); the weights are trained by lernr on simulated frames.
//!
//! Architecture (one source of truth: [`HouseholdVlConfig`]): five 3 × 3 convolutions with ReLU (strides
//! 2, 2, 2, 2, 1; 128 px in → 8 × 8 patches of 16 px), a 1 × 1 convolution to the embedding width for the patch
//! embeddings, and a linear layer on the mean of the last features for the global embedding. Input: RGB in
//! [0, 1], normalised with [`HouseholdVlConfig::pixel_mean`] / `pixel_std`.

use std::path::{Path, PathBuf};

use candle_core::{Device, Module, Tensor, D};
use candle_nn::{conv2d, linear, Conv2d, Conv2dConfig, Linear, VarBuilder};
use serde::{Deserialize, Serialize};

use super::clip::normalize_rows;
use super::minilm::MiniLmTextTower;
use super::vl::{DenseFeatures, VisionLanguage, VlIdentity};
use crate::error::{Error, Result};
use crate::imageops::resize_bilinear;

/// Where lernr's trained image tower lives (committed): `image_tower.safetensors` + `config.json`.
pub const DEFAULT_HOUSEHOLD_DIR: &str = "models/household-vl";
/// Inverse temperature of the cosine softmaxes the model is trained with (and queried with).
pub const HOUSEHOLD_LOGIT_SCALE: f32 = 20.0;
/// Default negative prompts of queries with this model.
pub const HOUSEHOLD_NEGATIVES: [&str; 3] = ["the floor", "the wall", "the ceiling"];
/// Frames per image-tower forward pass.
const HOUSEHOLD_BATCH: usize = 16;

/// Hyper-parameters of the image tower.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HouseholdVlConfig {
    /// Input side, pixels (frames are resized to it).
    pub image_size: usize,
    /// Output channels of the 3 × 3 convolutions.
    pub channels: Vec<usize>,
    /// Stride of each 3 × 3 convolution.
    pub strides: Vec<usize>,
    /// Embedding width (the text tower's).
    pub embed_dim: usize,
    pub pixel_mean: [f32; 3],
    pub pixel_std: [f32; 3],
}

impl Default for HouseholdVlConfig {
    fn default() -> Self {
        Self {
            image_size: 128,
            channels: vec![32, 64, 128, 192, 192],
            strides: vec![2, 2, 2, 2, 1],
            embed_dim: 384,
            pixel_mean: [0.5, 0.5, 0.5],
            pixel_std: [0.25, 0.25, 0.25],
        }
    }
}

impl HouseholdVlConfig {
    /// Patches per side.
    pub fn grid(&self) -> usize {
        self.image_size / self.strides.iter().product::<usize>()
    }
}

/// The image tower.
#[derive(Debug, Clone)]
pub struct HouseholdImageTower {
    pub config: HouseholdVlConfig,
    convs: Vec<Conv2d>,
    patch_proj: Conv2d,
    global_proj: Linear,
}

impl HouseholdImageTower {
    /// Tensors: `conv{i}.weight/bias`, `patch_proj.weight/bias` (1 × 1), `global_proj.weight/bias`.
    pub fn new(vb: VarBuilder, config: &HouseholdVlConfig) -> candle_core::Result<Self> {
        if config.channels.len() != config.strides.len() || config.channels.is_empty() {
            candle_core::bail!(
                "household VL config: channels and strides must have the same, non-zero length"
            );
        }
        let mut convs = Vec::new();
        let mut in_ch = 3;
        for (i, (&out_ch, &stride)) in config.channels.iter().zip(&config.strides).enumerate() {
            let cfg = Conv2dConfig {
                padding: 1,
                stride,
                ..Default::default()
            };
            convs.push(conv2d(in_ch, out_ch, 3, cfg, vb.pp(format!("conv{i}")))?);
            in_ch = out_ch;
        }
        Ok(Self {
            patch_proj: conv2d(
                in_ch,
                config.embed_dim,
                1,
                Conv2dConfig::default(),
                vb.pp("patch_proj"),
            )?,
            global_proj: linear(in_ch, config.embed_dim, vb.pp("global_proj"))?,
            convs,
            config: config.clone(),
        })
    }

    /// `(patches [B, embed, grid, grid], global [B, embed])`, not normalised, for normalised pixels
    /// `[B, 3, S, S]` with S = `image_size`.
    pub fn forward(&self, pixels: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        let mut x = pixels.clone();
        for conv in &self.convs {
            x = conv.forward(&x)?.relu()?;
        }
        let patches = self.patch_proj.forward(&x)?;
        let pooled = x.mean(D::Minus1)?.mean(D::Minus1)?;
        let global = self.global_proj.forward(&pooled)?;
        Ok((patches, global))
    }

    /// Normalises `[B, 3, S, S]` RGB in [0, 1] with the configured mean and std.
    pub fn normalize(&self, rgb: &Tensor) -> candle_core::Result<Tensor> {
        let dev = rgb.device();
        let mean = Tensor::new(&self.config.pixel_mean, dev)?.reshape((1, 3, 1, 1))?;
        let std = Tensor::new(&self.config.pixel_std, dev)?.reshape((1, 3, 1, 1))?;
        rgb.broadcast_sub(&mean)?.broadcast_div(&std)
    }
}

impl HouseholdVlConfig {
    /// Reads a config JSON file.
    pub fn from_json_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| Error::Weights {
            path: path.into(),
            msg: format!("not a household VL config: {e}"),
        })
    }
}

/// The prompt a query text is embedded as: short bare noun phrases get the article the training labels had
/// ("couch" → "a couch"); sentences and phrases with an article are kept as written.
pub fn query_prompt(text: &str) -> String {
    let t = text.trim();
    let first = t.split_whitespace().next().unwrap_or("").to_lowercase();
    let words = t.split_whitespace().count();
    if words > 3 || ["a", "an", "the"].contains(&first.as_str()) || t.ends_with('?') {
        t.to_string()
    } else if t.starts_with(['a', 'e', 'i', 'o', 'u', 'A', 'E', 'I', 'O', 'U']) {
        format!("an {t}")
    } else {
        format!("a {t}")
    }
}

/// lernr's household vision-language model as a [`VisionLanguage`] backend: the trained image tower for
/// pictures (dense 8 × 8 patch features and a global embedding from one pass) and frozen all-MiniLM-L6-v2 for
/// texts. A stand-in for CLIP that is trained on simulated apartments only.
pub struct HouseholdVl {
    pub tower: HouseholdImageTower,
    pub text: MiniLmTextTower,
    identity: VlIdentity,
}

impl HouseholdVl {
    /// Loads `dir/image_tower.safetensors` + `dir/config.json` and MiniLM from `minilm_dir`.
    pub fn load(dir: &Path, minilm_dir: &Path) -> Result<Self> {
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
        let vb = super::checkpoint::mmap_var_builder(&weights)?;
        let tower = HouseholdImageTower::new(vb, &config).map_err(|e| Error::Weights {
            path: weights.clone(),
            msg: format!("not a household image tower of this configuration: {e}"),
        })?;
        let text = MiniLmTextTower::load(minilm_dir)?;
        Self::from_parts(tower, text, weights)
    }

    /// A backend from loaded parts; `weights` names the image tower's file (hashed for the identity).
    pub fn from_parts(
        tower: HouseholdImageTower,
        text: MiniLmTextTower,
        weights: PathBuf,
    ) -> Result<Self> {
        let identity = VlIdentity {
            backend: "household".into(),
            sha256: crate::fsutil::sha256_file(&weights)?,
            weights,
            dim: tower.config.embed_dim,
        };
        Ok(Self {
            tower,
            text,
            identity,
        })
    }

    /// Unit-norm `(dense, global)` of frames `[3, H, W]` in [0, 1] (resized to the tower's input).
    pub fn embed_frames_both(
        &self,
        frames: &[&[f32]],
        height: usize,
        width: usize,
    ) -> Result<(Vec<DenseFeatures>, Vec<Vec<f32>>)> {
        let s = self.tower.config.image_size;
        let d = self.tower.config.embed_dim;
        let (mut dense, mut global) = (Vec::new(), Vec::new());
        for (i, f) in frames.iter().enumerate() {
            if f.len() != 3 * height * width {
                return Err(Error::InvalidArgument(format!(
                    "frame {i} has {} values, expected 3 × {height} × {width}",
                    f.len()
                )));
            }
        }
        for chunk in frames.chunks(HOUSEHOLD_BATCH) {
            let mut px = Vec::with_capacity(chunk.len() * 3 * s * s);
            for f in chunk {
                if height == s && width == s {
                    px.extend_from_slice(f);
                } else {
                    px.extend(resize_bilinear(f, 3, height, width, s, s));
                }
            }
            let x = Tensor::from_vec(px, (chunk.len(), 3, s, s), &Device::Cpu)?;
            let (patches, g) = self.tower.forward(&self.tower.normalize(&x)?)?;
            let (b, _, gh, gw) = patches.dims4()?;
            let rows = patches.permute((0, 2, 3, 1))?.reshape((b * gh * gw, d))?;
            let flat = normalize_rows(&rows)?.flatten_all()?.to_vec1::<f32>()?;
            for k in 0..b {
                dense.push(DenseFeatures {
                    grid_h: gh,
                    grid_w: gw,
                    dim: d,
                    data: flat[k * gh * gw * d..(k + 1) * gh * gw * d].to_vec(),
                });
            }
            global.extend(normalize_rows(&g)?.to_vec2::<f32>()?);
        }
        Ok((dense, global))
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
    /// to a model that never saw those words (10 eval apartments, dense: success 0.37 → 0.46, DTS 2.34 →
    /// 1.93 m).
    fn default_negatives(&self) -> Vec<String> {
        HOUSEHOLD_NEGATIVES.iter().map(|s| s.to_string()).collect()
    }

    fn embed_frames(
        &self,
        frames: &[&[f32]],
        height: usize,
        width: usize,
    ) -> Result<Vec<Vec<f32>>> {
        Ok(self.embed_frames_both(frames, height, width)?.1)
    }

    fn embed_images(&self, images: &[image::RgbImage]) -> Result<Vec<Vec<f32>>> {
        let s = self.tower.config.image_size as u32;
        let pixels: Vec<Vec<f32>> = images
            .iter()
            .map(|im| {
                let im = image::imageops::resize(im, s, s, image::imageops::FilterType::Triangle);
                crate::imageops::image_to_rgb(&im)
            })
            .collect();
        let refs: Vec<&[f32]> = pixels.iter().map(Vec::as_slice).collect();
        self.embed_frames(&refs, s as usize, s as usize)
    }

    fn embed_texts(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>> {
        if let Some(i) = texts.iter().position(|t| t.trim().is_empty()) {
            return Err(Error::InvalidArgument(format!("text {i} is empty")));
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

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
    fn query_prompts_follow_the_training_labels() {
        assert_eq!(query_prompt("couch"), "a couch");
        assert_eq!(query_prompt(" oven "), "an oven");
        assert_eq!(query_prompt("potted plant"), "a potted plant");
        assert_eq!(query_prompt("the floor"), "the floor");
        assert_eq!(query_prompt("a cup of coffee"), "a cup of coffee");
        assert_eq!(query_prompt("where can I sit?"), "where can I sit?");
    }
}
