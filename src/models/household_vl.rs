//! The image tower of lernr's household vision-language model: a small CNN mapping an RGB frame to a grid of
//! patch embeddings and a global embedding in the all-MiniLM-L6-v2 text space (384-d), so words and pictures
//! can be compared. The weights are trained by lernr on simulated frames through [`HouseholdImageTower::forward`]
//! (candle, differentiable); [`HouseholdVl`] embeds frames with the same network on the project's SIMD
//! convolution kernels (one frame per task, bias and ReLU fused), tested equal to it.
//!
//! Architecture (one source of truth: [`HouseholdVlConfig`]): five 3 × 3 convolutions, each with batch
//! normalisation and ReLU (strides 2, 2, 2, 2, 1; 128 px in → 8 × 8 patches of 16 px; at inference the batch
//! norms are folded into the convolutions), a 1 × 1 convolution to the embedding width for the patch
//! embeddings, and a linear layer on the mean of the last features (plain, or centre-weighted with
//! [`HouseholdVlConfig::centre_pooling_sigma_patches`]) for the global embedding. Input: RGB in
//! [0, 1], normalised with [`HouseholdVlConfig::pixel_mean`] / `pixel_std`.

use std::path::{Path, PathBuf};

use candle_core::{Module, Tensor, D};
use candle_nn::{
    batch_norm, conv2d, linear, BatchNorm, BatchNormConfig, Conv2d, Conv2dConfig, Linear, ModuleT,
    VarBuilder,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::kernels::{normalize_pixels, ConvKernel};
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
    /// Adds a linear map of the frame's mean feature (the global pooling's input) to every patch embedding
    /// (`context_proj`, no bias): each patch knows the whole view, e.g. which room it is in. Absent in older
    /// config files: off.
    #[serde(default)]
    pub global_context: bool,
    /// Batch normalisation after every 3 × 3 convolution (before its ReLU; tensors `bn{i}.weight/bias/
    /// running_mean/running_var`). Training normalises with batch statistics, inference with the running
    /// ones, folded into the convolution. Absent in older config files: off.
    #[serde(default)]
    pub batch_norm: bool,
    /// Centre-weighted global pooling: the global embedding's input is the mean of the last features weighted
    /// by a Gaussian of this standard deviation, in patches, around the grid's centre
    /// ([`HouseholdVlConfig::pooling_weights`]), instead of their plain mean — an object crop's class is the
    /// object in its middle, not its neighbours at the edges. Absent in older config files: plain mean.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centre_pooling_sigma_patches: Option<f64>,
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
            global_context: false,
            batch_norm: true,
            centre_pooling_sigma_patches: None,
        }
    }
}

impl HouseholdVlConfig {
    /// Patches per side.
    pub fn grid(&self) -> usize {
        self.image_size / self.strides.iter().product::<usize>()
    }

    /// Weights of the global pooling over the `grid × grid` last features (row-major, summing to 1): equal
    /// without [`Self::centre_pooling_sigma_patches`], else `exp(−r² / 2σ²)` of each patch centre's distance
    /// `r` (patches) from the grid's centre, normalised.
    pub fn pooling_weights(&self) -> Vec<f32> {
        let g = self.grid();
        let centre = (g as f64 - 1.0) / 2.0;
        let raw: Vec<f64> = (0..g * g)
            .map(|p| match self.centre_pooling_sigma_patches {
                Some(sigma) => {
                    let (dy, dx) = ((p / g) as f64 - centre, (p % g) as f64 - centre);
                    (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp()
                }
                None => 1.0,
            })
            .collect();
        let total: f64 = raw.iter().sum();
        raw.iter().map(|w| (w / total) as f32).collect()
    }
}

/// The image tower.
#[derive(Debug, Clone)]
pub struct HouseholdImageTower {
    pub config: HouseholdVlConfig,
    convs: Vec<Conv2d>,
    /// With [`HouseholdVlConfig::batch_norm`]: one per convolution.
    norms: Vec<BatchNorm>,
    patch_proj: Conv2d,
    global_proj: Linear,
    context_proj: Option<Linear>,
    /// `[1, 1, grid, grid]` [`HouseholdVlConfig::pooling_weights`], with centre-weighted pooling.
    centre_pooling: Option<Tensor>,
}

impl HouseholdImageTower {
    /// Tensors: `conv{i}.weight/bias`, `patch_proj.weight/bias` (1 × 1), `global_proj.weight/bias`, and with
    /// [`HouseholdVlConfig::global_context`] `context_proj.weight`, with [`HouseholdVlConfig::batch_norm`]
    /// `bn{i}.weight/bias/running_mean/running_var`.
    pub fn new(vb: VarBuilder, config: &HouseholdVlConfig) -> candle_core::Result<Self> {
        if config.channels.len() != config.strides.len() || config.channels.is_empty() {
            candle_core::bail!(
                "household VL config: channels and strides must have the same, non-zero length"
            );
        }
        let (mut convs, mut norms) = (Vec::new(), Vec::new());
        let mut in_ch = 3;
        for (i, (&out_ch, &stride)) in config.channels.iter().zip(&config.strides).enumerate() {
            let cfg = Conv2dConfig {
                padding: 1,
                stride,
                ..Default::default()
            };
            convs.push(conv2d(in_ch, out_ch, 3, cfg, vb.pp(format!("conv{i}")))?);
            if config.batch_norm {
                norms.push(batch_norm(
                    out_ch,
                    BatchNormConfig::default(),
                    vb.pp(format!("bn{i}")),
                )?);
            }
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
            context_proj: if config.global_context {
                Some(candle_nn::linear_no_bias(
                    in_ch,
                    config.embed_dim,
                    vb.pp("context_proj"),
                )?)
            } else {
                None
            },
            convs,
            norms,
            centre_pooling: match config.centre_pooling_sigma_patches {
                Some(_) => {
                    let g = config.grid();
                    Some(Tensor::from_vec(
                        config.pooling_weights(),
                        (1, 1, g, g),
                        vb.device(),
                    )?)
                }
                None => None,
            },
            config: config.clone(),
        })
    }

    /// `(patches [B, embed, grid, grid], global [B, embed])`, not normalised, for normalised pixels
    /// `[B, 3, S, S]` with S = `image_size` (inference: batch norms use their running statistics).
    pub fn forward(&self, pixels: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        self.forward_t(pixels, false)
    }

    /// As [`Self::forward`]; with `train` the batch norms normalise with the batch's statistics and update
    /// their running ones (training steps).
    pub fn forward_t(&self, pixels: &Tensor, train: bool) -> candle_core::Result<(Tensor, Tensor)> {
        let mut x = pixels.clone();
        for (i, conv) in self.convs.iter().enumerate() {
            x = conv.forward(&x)?;
            if let Some(norm) = self.norms.get(i) {
                x = norm.forward_t(&x, train)?;
            }
            x = x.relu()?;
        }
        let mut patches = self.patch_proj.forward(&x)?;
        let pooled = match &self.centre_pooling {
            None => x.mean(D::Minus1)?.mean(D::Minus1)?,
            Some(weights) => x.broadcast_mul(weights)?.sum(D::Minus1)?.sum(D::Minus1)?,
        };
        if let Some(context) = &self.context_proj {
            patches =
                patches.broadcast_add(&context.forward(&pooled)?.unsqueeze(2)?.unsqueeze(3)?)?;
        }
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

/// The image tower on the project's SIMD convolution kernels, for inference: the same function as
/// [`HouseholdImageTower::forward`] (which training differentiates through candle's autograd; a test holds the
/// two equal), one frame at a time on planar buffers — no im2col of the whole batch, bias and ReLU fused.
#[derive(Debug, Clone)]
struct FastTower {
    /// Per 3 × 3 convolution: kernel, bias, stride.
    convs: Vec<(ConvKernel, Vec<f32>, usize)>,
    /// `[embed, channels]` row-major.
    patch_weight: Vec<f32>,
    patch_bias: Vec<f32>,
    /// `[embed, channels]` row-major.
    global_weight: Vec<f32>,
    global_bias: Vec<f32>,
    /// `[embed, channels]` row-major, with [`HouseholdVlConfig::global_context`].
    context_weight: Option<Vec<f32>>,
    /// [`HouseholdVlConfig::pooling_weights`], with centre-weighted pooling.
    centre_pooling: Option<Vec<f32>>,
}

impl FastTower {
    fn new(tower: &HouseholdImageTower) -> candle_core::Result<Self> {
        let flat = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
        let bias = |b: Option<&Tensor>, n: usize| match b {
            Some(b) => flat(b),
            None => Ok(vec![0f32; n]),
        };
        let mut convs = Vec::new();
        let mut in_ch = 3;
        for (i, (conv, (&out_ch, &stride))) in tower
            .convs
            .iter()
            .zip(tower.config.channels.iter().zip(&tower.config.strides))
            .enumerate()
        {
            let mut weight = flat(conv.weight())?;
            let mut b = bias(conv.bias(), out_ch)?;
            if let Some(norm) = tower.norms.get(i) {
                // Inference batch norm folded in: y = (conv(x) + b − mean) · γ / √(var + ε) + β.
                let (mean, var) = (flat(norm.running_mean())?, flat(norm.running_var())?);
                let (gamma, beta) = match norm.weight_and_bias() {
                    Some((g, be)) => (flat(g)?, flat(be)?),
                    None => (vec![1f32; out_ch], vec![0f32; out_ch]),
                };
                let per_out = weight.len() / out_ch;
                for o in 0..out_ch {
                    let scale = gamma[o] / (var[o] + norm.eps() as f32).sqrt();
                    weight[o * per_out..(o + 1) * per_out]
                        .iter_mut()
                        .for_each(|w| *w *= scale);
                    b[o] = (b[o] - mean[o]) * scale + beta[o];
                }
            }
            let kernel = ConvKernel::new(&weight, out_ch, in_ch, 3);
            convs.push((kernel, b, stride));
            in_ch = out_ch;
        }
        let e = tower.config.embed_dim;
        Ok(Self {
            convs,
            patch_weight: flat(tower.patch_proj.weight())?,
            patch_bias: bias(tower.patch_proj.bias(), e)?,
            global_weight: flat(tower.global_proj.weight())?,
            global_bias: bias(tower.global_proj.bias(), e)?,
            context_weight: tower
                .context_proj
                .as_ref()
                .map(|l| flat(l.weight()))
                .transpose()?,
            centre_pooling: tower
                .config
                .centre_pooling_sigma_patches
                .map(|_| tower.config.pooling_weights()),
        })
    }

    /// `(patches [grid², embed] row-major, global [embed])`, not normalised, of one planar RGB frame
    /// `[3, S, S]` in [0, 1] (S = `config.image_size`, the config the tower was built with); `threads` for the
    /// GEMMs.
    fn forward_frame(
        &self,
        config: &HouseholdVlConfig,
        rgb: &[f32],
        threads: usize,
    ) -> (Vec<f32>, Vec<f32>) {
        let size = config.image_size;
        let mut x: Vec<f32> = rgb.to_vec();
        for (c, chunk) in x.chunks_mut(size * size).enumerate() {
            let (m, inv) = (config.pixel_mean[c], 1.0 / config.pixel_std[c]);
            chunk.iter_mut().for_each(|v| *v = (*v - m) * inv);
        }
        let (mut h, mut w) = (size, size);
        for (kernel, bias, stride) in &self.convs {
            let (mut y, oh, ow) = kernel.forward(&x, h, w, *stride, 1, threads);
            for (p, b) in y.chunks_mut(oh * ow).zip(bias) {
                p.iter_mut().for_each(|v| *v = (*v + b).max(0.0));
            }
            (x, h, w) = (y, oh, ow);
        }
        // The tower's constructor rejects empty channel lists.
        let c = config.channels.last().copied().unwrap_or(3);
        let (e, n) = (config.embed_dim, h * w);
        // Patch embeddings: [embed, channels] · [channels, patches], written transposed with the bias.
        let mut by_embed = vec![0f32; e * n];
        super::kernels::sgemm(
            e,
            n,
            c,
            &self.patch_weight,
            c,
            &x,
            n,
            1,
            &mut by_embed,
            false,
            threads,
        );
        let pooled: Vec<f32> = match &self.centre_pooling {
            None => x
                .chunks(n)
                .map(|p| p.iter().sum::<f32>() / n as f32)
                .collect(),
            Some(weights) => x
                .chunks(n)
                .map(|p| p.iter().zip(weights).map(|(v, w)| v * w).sum::<f32>())
                .collect(),
        };
        let project = |weight: &[f32], k: usize| -> f32 {
            weight[k * c..(k + 1) * c]
                .iter()
                .zip(&pooled)
                .map(|(w, v)| w * v)
                .sum()
        };
        // Per embedding channel: the patch bias plus, with global context, the frame's context term.
        let offset: Vec<f32> = (0..e)
            .map(|k| {
                self.patch_bias[k]
                    + self
                        .context_weight
                        .as_deref()
                        .map_or(0.0, |w| project(w, k))
            })
            .collect();
        let mut patches = vec![0f32; n * e];
        for (k, row) in by_embed.chunks(n).enumerate() {
            for (p, v) in row.iter().enumerate() {
                patches[p * e + k] = v + offset[k];
            }
        }
        let global = (0..e)
            .map(|k| project(&self.global_weight, k) + self.global_bias[k])
            .collect();
        (patches, global)
    }
}

impl HouseholdVlConfig {
    /// SHA-256 (hex) of the config as canonical JSON (serde's field order, no whitespace): two configs that
    /// load the same weights into different networks (e.g. another global pooling) differ here.
    pub fn sha256(&self) -> Result<String> {
        use sha2::Digest;
        let json = serde_json::to_vec(self)
            .map_err(|e| Error::InvalidArgument(format!("household VL config: {e}")))?;
        Ok(format!("{:x}", sha2::Sha256::digest(&json)))
    }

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
    fast: FastTower,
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
            config_sha256: Some(tower.config.sha256()?),
        };
        let fast = FastTower::new(&tower)?;
        Ok(Self {
            tower,
            text,
            fast,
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
        for (i, f) in frames.iter().enumerate() {
            if f.len() != 3 * height * width {
                return Err(Error::InvalidArgument(format!(
                    "frame {i} has {} values, expected 3 × {height} × {width}",
                    f.len()
                )));
            }
        }
        let (g, d) = (self.tower.config.grid(), self.tower.config.embed_dim);
        let embed_one = |f: &&[f32], threads: usize| {
            let resized;
            let px: &[f32] = if height == s && width == s {
                f
            } else {
                resized = resize_bilinear(f, 3, height, width, s, s);
                &resized
            };
            let (mut patches, mut global) =
                self.fast.forward_frame(&self.tower.config, px, threads);
            // Unit norm per patch row and for the global vector (each a [C = d, N = 1] buffer).
            patches
                .chunks_mut(d)
                .for_each(|row| normalize_pixels(row, 1));
            normalize_pixels(&mut global, 1);
            (
                DenseFeatures {
                    grid_h: g,
                    grid_w: g,
                    dim: d,
                    data: patches,
                },
                global,
            )
        };
        // Frames in parallel, or one frame with parallel GEMMs.
        let out: Vec<(DenseFeatures, Vec<f32>)> = if frames.len() == 1 {
            vec![embed_one(&frames[0], rayon::current_num_threads())]
        } else {
            frames.par_iter().map(|f| embed_one(f, 1)).collect()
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
            let (got_patches, got_global) = fast.forward_frame(cfg, &rgb, threads);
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
}
