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

use std::sync::Arc;

use super::efficientnet_lite::EfficientNetLite;
use super::minilm::MiniLmTextTower;
use crate::core::error::{Error, Result};
use crate::core::image::resize_bilinear;
use crate::kernels::{normalize_pixels, ConvKernel};
use crate::vl::{max_label_probability, DenseFeatures, PatchWeighting, VisionLanguage, VlIdentity};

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
    /// A frozen pretrained backbone (v3): the tower is then two trained heads on its features, and
    /// `channels`, `strides`, `batch_norm`, `global_context`, the pixel statistics and the centre pooling are
    /// unused. Absent in older config files: the from-scratch CNN.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backbone: Option<BackboneConfig>,
}

/// Which frozen backbone feeds the heads, and the file it was trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BackboneConfig {
    /// `"efficientnet-lite0"` (the only one so far).
    pub name: String,
    /// The block whose output (stride 16: one vector per patch) joins the head features.
    pub tap_block: usize,
    /// Hidden width of both heads' two-layer MLP (0: linear heads).
    pub head_hidden: usize,
    /// SHA-256 of the backbone's `model.safetensors` the heads were trained on (checked at load).
    pub sha256: Option<String>,
    /// Blocks from this one on and the head convolution were fine-tuned with the heads: their folded weights
    /// are in the heads file (`backbone.blocks.{i}.…`, `backbone.head.…`; see
    /// [`EfficientNetLite::top_tensors`]) and replace the pretrained ones at load. Absent: the backbone is
    /// frozen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tuned_from_block: Option<usize>,
}

/// Prefix of a fine-tuned backbone top's tensors in the heads file.
pub const TUNED_BACKBONE_PREFIX: &str = "backbone";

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
            backbone: None,
        }
    }
}

impl HouseholdVlConfig {
    /// The v3 architecture: heads on frozen EfficientNet-Lite0 features (block 10, stride 16, 112 channels,
    /// plus the 1280-channel head convolution at stride 32 repeated over its 2 × 2 patches), 128 px in, 8 × 8
    /// patches. `sha256`: of the backbone weights the heads are trained on.
    pub fn efficientnet_lite0(head_hidden: usize, sha256: Option<String>) -> Self {
        Self {
            backbone: Some(BackboneConfig {
                name: "efficientnet-lite0".into(),
                tap_block: 10,
                head_hidden,
                sha256,
                tuned_from_block: None,
            }),
            ..Self::default()
        }
    }

    /// Patches per side.
    pub fn grid(&self) -> usize {
        if self.backbone.is_some() {
            return self.image_size / 16;
        }
        self.image_size / self.strides.iter().product::<usize>()
    }

    /// Width of the per-patch backbone features the heads read (tap channels + head channels).
    pub fn backbone_feature_dim(&self) -> usize {
        let lite = super::efficientnet_lite::EfficientNetLiteConfig::lite0();
        match &self.backbone {
            Some(b) => lite.channels_after(b.tap_block) + lite.head_channels,
            None => 0,
        }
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

/// The from-scratch CNN's layers.
#[derive(Debug, Clone)]
struct ScratchParts {
    convs: Vec<Conv2d>,
    /// With [`HouseholdVlConfig::batch_norm`]: one per convolution.
    norms: Vec<BatchNorm>,
    patch_proj: Conv2d,
    global_proj: Linear,
    context_proj: Option<Linear>,
    /// `[1, 1, grid, grid]` [`HouseholdVlConfig::pooling_weights`], with centre-weighted pooling.
    centre_pooling: Option<Tensor>,
}

/// The trained heads of a backbone tower (v3), differentiable: standardised backbone features → (optionally a
/// hidden ReLU layer) → embedding, one head per patch and one on the patches' mean. Tensors
/// `dense_norm.mean/inv_std`, `global_norm.mean/inv_std` (`[F]`: feature statistics of the training set, fixed
/// before training), `dense1`, `dense2`, `global1`, `global2` (`dense2`/`global2` only with a hidden layer).
#[derive(Debug, Clone)]
pub struct BackboneHeads {
    dense: Vec<Linear>,
    global: Vec<Linear>,
    dense_norm: (Tensor, Tensor),
    global_norm: (Tensor, Tensor),
}

/// Names of the feature statistics (not trained: excluded from the optimiser).
pub const BACKBONE_NORM_TENSORS: [&str; 4] = [
    "dense_norm.mean",
    "dense_norm.inv_std",
    "global_norm.mean",
    "global_norm.inv_std",
];

impl BackboneHeads {
    fn new(
        vb: &VarBuilder,
        features: usize,
        hidden: usize,
        embed: usize,
    ) -> candle_core::Result<Self> {
        let mlp = |name: &str| -> candle_core::Result<Vec<Linear>> {
            if hidden == 0 {
                Ok(vec![linear(features, embed, vb.pp(format!("{name}1")))?])
            } else {
                Ok(vec![
                    linear(features, hidden, vb.pp(format!("{name}1")))?,
                    linear(hidden, embed, vb.pp(format!("{name}2")))?,
                ])
            }
        };
        let norm = |name: &str| -> candle_core::Result<(Tensor, Tensor)> {
            Ok((
                vb.get_with_hints(
                    features,
                    &format!("{name}.mean"),
                    candle_nn::Init::Const(0.0),
                )?,
                vb.get_with_hints(
                    features,
                    &format!("{name}.inv_std"),
                    candle_nn::Init::Const(1.0),
                )?,
            ))
        };
        Ok(Self {
            dense: mlp("dense")?,
            global: mlp("global")?,
            dense_norm: norm("dense_norm")?,
            global_norm: norm("global_norm")?,
        })
    }

    fn run(
        layers: &[Linear],
        norm: &(Tensor, Tensor),
        x: &Tensor,
        dropout: Option<&mut SeededDropout>,
    ) -> candle_core::Result<Tensor> {
        let mut x = x.broadcast_sub(&norm.0)?.broadcast_mul(&norm.1)?;
        if let Some(dropout) = dropout {
            x = dropout.apply(&x)?;
        }
        for (i, layer) in layers.iter().enumerate() {
            if i > 0 {
                x = x.relu()?;
            }
            x = layer.forward(&x)?;
        }
        Ok(x)
    }

    /// Patch embeddings `[N, embed]` of per-patch backbone features `[N, F]`, not normalised; `dropout` on the
    /// standardised input (training; `None` at inference).
    pub fn dense_t(
        &self,
        features: &Tensor,
        dropout: Option<&mut SeededDropout>,
    ) -> candle_core::Result<Tensor> {
        Self::run(&self.dense, &self.dense_norm, features, dropout)
    }

    /// Global embeddings `[B, embed]` of the patch-mean backbone features `[B, F]`, not normalised.
    pub fn global_t(
        &self,
        pooled: &Tensor,
        dropout: Option<&mut SeededDropout>,
    ) -> candle_core::Result<Tensor> {
        Self::run(&self.global, &self.global_norm, pooled, dropout)
    }
}

/// Inverted dropout whose masks come from a seeded generator, so that a seeded training run repeats exactly:
/// candle's random tensors cannot be seeded on the CPU (`Device::set_seed` fails there), and with
/// `candle_nn::ops::dropout` two runs of the same recipe trained different weights.
pub struct SeededDropout {
    /// Probability of zeroing an element, in [0, 1); kept elements are scaled by `1 / (1 − p)`.
    p: f32,
    rng: crate::core::rng::SimRng,
}

impl SeededDropout {
    /// Dropout with probability `p` (in [0, 1)) drawing its masks from `rng`.
    pub fn new(p: f32, rng: crate::core::rng::SimRng) -> candle_core::Result<Self> {
        if !(0.0..1.0).contains(&p) {
            candle_core::bail!("dropout probability has to be in [0, 1), got {p}");
        }
        Ok(Self { p, rng })
    }

    /// `x` with each element zeroed with probability `p`, the others scaled by `1 / (1 − p)`.
    pub fn apply(&mut self, x: &Tensor) -> candle_core::Result<Tensor> {
        if self.p == 0.0 {
            return Ok(x.clone());
        }
        let (p, scale) = (self.p as f64, 1.0 / (1.0 - self.p));
        let mask: Vec<f32> = (0..x.elem_count())
            .map(|_| if self.rng.chance(p) { 0.0 } else { scale })
            .collect();
        x * Tensor::from_vec(mask, x.shape(), x.device())?
    }
}

/// The backbone's two feature maps of one frame, as the heads read them (interleaved `[h, w, c]`).
struct BackboneMaps {
    /// The tap block's output: one row of `tap_channels` per patch.
    tap: Vec<f32>,
    tap_channels: usize,
    grid_w: usize,
    /// The head convolution's output: one row of `head_channels` per stride-32 cell.
    head: Vec<f32>,
    head_channels: usize,
    head_h: usize,
    head_w: usize,
}

impl BackboneMaps {
    fn of(net: &EfficientNetLite, config: &HouseholdVlConfig, rgb: &[f32], threads: usize) -> Self {
        let tap_block = config.backbone.as_ref().map_or(10, |b| b.tap_block);
        let s = config.image_size;
        let mut f = net.features(rgb, s, s, &[tap_block], true, threads);
        let (tap, tap_channels, _, grid_w) = f.taps.remove(0);
        let (head, head_h, head_w) = f.head.take().unwrap_or((Vec::new(), 0, 0));
        Self {
            tap,
            tap_channels,
            grid_w,
            head,
            head_channels: net.config.head_channels,
            head_h,
            head_w,
        }
    }

    fn patches(&self) -> usize {
        self.tap.len() / self.tap_channels.max(1)
    }

    /// The stride-32 cell containing patch `p` (nearest upsampling ×2).
    fn cell_of(&self, p: usize) -> usize {
        patch_cell(p, self.grid_w, self.head_h, self.head_w)
    }

    fn tap_row(&self, p: usize) -> &[f32] {
        &self.tap[p * self.tap_channels..(p + 1) * self.tap_channels]
    }

    fn head_row(&self, cell: usize) -> &[f32] {
        &self.head[cell * self.head_channels..(cell + 1) * self.head_channels]
    }
}

/// The stride-32 cell (row-major in `head_h × head_w`) that contains stride-16 patch `p` of a grid `grid_w`
/// patches wide: the head features are upsampled ×2, nearest.
pub fn patch_cell(p: usize, grid_w: usize, head_h: usize, head_w: usize) -> usize {
    let (y, x) = (p / grid_w, p % grid_w);
    (y / 2).min(head_h.saturating_sub(1)) * head_w + (x / 2).min(head_w.saturating_sub(1))
}

/// Per-patch backbone features of one planar RGB frame `[3, S, S]` in [0, 1]: `[grid², F]` row-major, each
/// row the tap block's vector of that patch followed by the head convolution's vector of the stride-32 cell
/// that contains it (nearest upsampling ×2).
pub fn backbone_patch_features(
    net: &EfficientNetLite,
    config: &HouseholdVlConfig,
    rgb: &[f32],
    threads: usize,
) -> Vec<f32> {
    let maps = BackboneMaps::of(net, config, rgb, threads);
    let n = maps.patches();
    let mut out = Vec::with_capacity(n * (maps.tap_channels + maps.head_channels));
    for p in 0..n {
        out.extend_from_slice(maps.tap_row(p));
        out.extend_from_slice(maps.head_row(maps.cell_of(p)));
    }
    out
}

/// The mean over patches of [`backbone_patch_features`] `[grid², F]`: the global head's input `[F]`.
pub fn pooled_features(patch_features: &[f32], features: usize) -> Vec<f32> {
    let n = patch_features.len() / features.max(1);
    let mut pooled = vec![0f32; features];
    for row in patch_features.chunks_exact(features) {
        pooled.iter_mut().zip(row).for_each(|(a, v)| *a += v);
    }
    pooled.iter_mut().for_each(|v| *v /= n.max(1) as f32);
    pooled
}

/// The image tower: the from-scratch CNN, or trained heads on a frozen backbone
/// ([`HouseholdVlConfig::backbone`]).
#[derive(Debug, Clone)]
pub struct HouseholdImageTower {
    pub config: HouseholdVlConfig,
    scratch: Option<ScratchParts>,
    heads: Option<BackboneHeads>,
    backbone: Option<Arc<EfficientNetLite>>,
}

impl HouseholdImageTower {
    /// Tensors: `conv{i}.weight/bias`, `patch_proj.weight/bias` (1 × 1), `global_proj.weight/bias`, and with
    /// [`HouseholdVlConfig::global_context`] `context_proj.weight`, with [`HouseholdVlConfig::batch_norm`]
    /// `bn{i}.weight/bias/running_mean/running_var`; with a backbone, those of [`BackboneHeads`] (and the
    /// backbone itself comes through [`Self::with_backbone`]).
    pub fn new(vb: VarBuilder, config: &HouseholdVlConfig) -> candle_core::Result<Self> {
        if let Some(b) = &config.backbone {
            if b.name != "efficientnet-lite0" {
                candle_core::bail!("household VL config: unknown backbone {:?}", b.name);
            }
            return Ok(Self {
                config: config.clone(),
                scratch: None,
                heads: Some(BackboneHeads::new(
                    &vb,
                    config.backbone_feature_dim(),
                    b.head_hidden,
                    config.embed_dim,
                )?),
                backbone: None,
            });
        }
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
        let scratch = ScratchParts {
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
        };
        Ok(Self {
            config: config.clone(),
            scratch: Some(scratch),
            heads: None,
            backbone: None,
        })
    }

    /// Attaches the frozen backbone a backbone config's heads read (needed for [`Self::forward_rgb_t`] and
    /// inference).
    pub fn with_backbone(mut self, net: Arc<EfficientNetLite>) -> Self {
        self.backbone = Some(net);
        self
    }

    /// The trained heads, for a backbone config.
    pub fn heads(&self) -> Option<&BackboneHeads> {
        self.heads.as_ref()
    }

    /// `(patches [B, embed, grid, grid], global [B, embed])`, not normalised, for normalised pixels
    /// `[B, 3, S, S]` with S = `image_size` (inference: batch norms use their running statistics). From-scratch
    /// towers only (a backbone tower reads RGB: [`Self::forward_rgb_t`]).
    pub fn forward(&self, pixels: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        self.forward_t(pixels, false)
    }

    /// As [`Self::forward`]; with `train` the batch norms normalise with the batch's statistics and update
    /// their running ones (training steps).
    pub fn forward_t(&self, pixels: &Tensor, train: bool) -> candle_core::Result<(Tensor, Tensor)> {
        let Some(parts) = &self.scratch else {
            candle_core::bail!("a backbone tower embeds RGB through forward_rgb_t");
        };
        let mut x = pixels.clone();
        for (i, conv) in parts.convs.iter().enumerate() {
            x = conv.forward(&x)?;
            if let Some(norm) = parts.norms.get(i) {
                x = norm.forward_t(&x, train)?;
            }
            x = x.relu()?;
        }
        let mut patches = parts.patch_proj.forward(&x)?;
        let pooled = match &parts.centre_pooling {
            None => x.mean(D::Minus1)?.mean(D::Minus1)?,
            Some(weights) => x.broadcast_mul(weights)?.sum(D::Minus1)?.sum(D::Minus1)?,
        };
        if let Some(context) = &parts.context_proj {
            patches =
                patches.broadcast_add(&context.forward(&pooled)?.unsqueeze(2)?.unsqueeze(3)?)?;
        }
        let global = parts.global_proj.forward(&pooled)?;
        Ok((patches, global))
    }

    /// `(patches [B, embed, grid, grid], global [B, embed])`, not normalised, of RGB `[B, 3, S, S]` in [0, 1]:
    /// either tower (the scratch CNN normalises with the configured statistics; a backbone tower runs its
    /// frozen backbone, then the heads). `train`: batch statistics in the scratch CNN's batch norms; a backbone
    /// tower's heads run without dropout either way (their trainer applies its own, seeded).
    pub fn forward_rgb_t(
        &self,
        rgb: &Tensor,
        train: bool,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let Some(heads) = &self.heads else {
            return self.forward_t(&self.normalize(rgb)?, train);
        };
        let Some(net) = &self.backbone else {
            candle_core::bail!(
                "backbone tower without its backbone (HouseholdImageTower::with_backbone)"
            );
        };
        let (b, _, s, _) = rgb.dims4()?;
        let flat: Vec<f32> = rgb.flatten_all()?.to_vec1()?;
        let f = self.config.backbone_feature_dim();
        let per: Vec<Vec<f32>> = flat
            .par_chunks(3 * s * s)
            .map(|px| backbone_patch_features(net, &self.config, px, 1))
            .collect();
        let g2 = per.first().map_or(0, |p| p.len() / f);
        let pooled: Vec<f32> = per.iter().flat_map(|p| pooled_features(p, f)).collect();
        let dev = rgb.device();
        let patch_in = Tensor::from_vec(per.concat(), (b * g2, f), dev)?;
        let pooled = Tensor::from_vec(pooled, (b, f), dev)?;
        let patches = heads.dense_t(&patch_in, None)?;
        let g = (g2 as f64).sqrt().round() as usize;
        let patches = patches
            .reshape((b, g, g, self.config.embed_dim))?
            .permute((0, 3, 1, 2))?;
        Ok((patches, heads.global_t(&pooled, None)?))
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
struct FastScratch {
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

impl FastScratch {
    fn new(tower: &HouseholdImageTower, parts: &ScratchParts) -> candle_core::Result<Self> {
        let flat = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
        let bias = |b: Option<&Tensor>, n: usize| match b {
            Some(b) => flat(b),
            None => Ok(vec![0f32; n]),
        };
        let mut convs = Vec::new();
        let mut in_ch = 3;
        for (i, (conv, (&out_ch, &stride))) in parts
            .convs
            .iter()
            .zip(tower.config.channels.iter().zip(&tower.config.strides))
            .enumerate()
        {
            let mut weight = flat(conv.weight())?;
            let mut b = bias(conv.bias(), out_ch)?;
            if let Some(norm) = parts.norms.get(i) {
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
            patch_weight: flat(parts.patch_proj.weight())?,
            patch_bias: bias(parts.patch_proj.bias(), e)?,
            global_weight: flat(parts.global_proj.weight())?,
            global_bias: bias(parts.global_proj.bias(), e)?,
            context_weight: parts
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
        crate::kernels::sgemm(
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

/// [`BackboneHeads`] on plain buffers: `(weight [in, out] row-major (in-major, for
/// [`crate::kernels::rows_matmul`]), bias)` per layer, the feature statistics.
#[derive(Debug, Clone)]
struct FastHeads {
    dense: Vec<(Vec<f32>, Vec<f32>)>,
    global: Vec<(Vec<f32>, Vec<f32>)>,
    dense_norm: (Vec<f32>, Vec<f32>),
    global_norm: (Vec<f32>, Vec<f32>),
}

impl FastHeads {
    fn new(heads: &BackboneHeads) -> candle_core::Result<Self> {
        let flat = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
        let layers = |ls: &[Linear]| -> candle_core::Result<Vec<(Vec<f32>, Vec<f32>)>> {
            ls.iter()
                .map(|l| {
                    let (out, inp) = l.weight().dims2()?;
                    Ok((
                        crate::kernels::in_major(&flat(l.weight())?, out, inp),
                        match l.bias() {
                            Some(b) => flat(b)?,
                            None => vec![0f32; out],
                        },
                    ))
                })
                .collect()
        };
        Ok(Self {
            dense: layers(&heads.dense)?,
            global: layers(&heads.global)?,
            dense_norm: (flat(&heads.dense_norm.0)?, flat(&heads.dense_norm.1)?),
            global_norm: (flat(&heads.global_norm.0)?, flat(&heads.global_norm.1)?),
        })
    }

    /// `(patches [grid², embed], global [embed])` of one frame. The dense head's first layer is split: the
    /// tap part per patch, the head-convolution part once per stride-32 cell (each repeats over 2 × 2 patches
    /// in the features), so the 1280-wide half costs a quarter of a per-patch product.
    fn forward_frame(
        &self,
        net: &EfficientNetLite,
        config: &HouseholdVlConfig,
        rgb: &[f32],
        threads: usize,
    ) -> (Vec<f32>, Vec<f32>) {
        let maps = BackboneMaps::of(net, config, rgb, threads);
        let (tc, hc) = (maps.tap_channels, maps.head_channels);
        let f = tc + hc;
        let (mean, inv) = &self.dense_norm;
        let standardise = |rows: &[f32], width: usize, offset: usize| -> Vec<f32> {
            rows.chunks_exact(width)
                .flat_map(|row| {
                    row.iter()
                        .enumerate()
                        .map(move |(i, v)| (v - mean[offset + i]) * inv[offset + i])
                })
                .collect()
        };
        let (tap_std, head_std) = (
            standardise(&maps.tap, tc, 0),
            standardise(&maps.head, hc, tc),
        );
        let (w0, b0) = &self.dense[0];
        let out = b0.len();
        let (n, cells) = (maps.patches(), maps.head_h * maps.head_w);
        let mut by_patch = vec![0f32; n * out];
        let mut by_cell = vec![0f32; cells * out];
        // The two halves of the first layer side by side (each a single-threaded GEMM).
        // (In-major weights: the tap half is their first `tc` rows, the head half the rest.)
        let mut tap_half =
            || crate::kernels::rows_matmul(&tap_std, tc, &w0[..tc * out], out, &mut by_patch, 1);
        let mut head_half =
            || crate::kernels::rows_matmul(&head_std, hc, &w0[tc * out..], out, &mut by_cell, 1);
        if threads > 1 {
            rayon::join(tap_half, head_half);
        } else {
            tap_half();
            head_half();
        }
        // Global input: the mean of the per-patch features (each patch's tap row and its cell's head row).
        let mut pooled = vec![0f32; f];
        for (p, row) in by_patch.chunks_exact_mut(out).enumerate() {
            let q = maps.cell_of(p);
            let cell = &by_cell[q * out..(q + 1) * out];
            for ((v, c), b) in row.iter_mut().zip(cell).zip(b0) {
                *v += c + b;
            }
            pooled[..tc]
                .iter_mut()
                .zip(maps.tap_row(p))
                .for_each(|(a, v)| *a += v / n as f32);
            pooled[tc..]
                .iter_mut()
                .zip(maps.head_row(q))
                .for_each(|(a, v)| *a += v / n as f32);
        }
        let patches = Self::layers_from(&self.dense[1..], by_patch, out, true, threads);
        let global = Self::run(&self.global, &self.global_norm, &pooled, f, 1);
        (patches, global)
    }

    /// The remaining layers (ReLU before each) on `[n, width]` activations.
    fn layers_from(
        layers: &[(Vec<f32>, Vec<f32>)],
        mut cur: Vec<f32>,
        mut width: usize,
        relu_first: bool,
        threads: usize,
    ) -> Vec<f32> {
        let n = cur.len() / width.max(1);
        for (i, (w, b)) in layers.iter().enumerate() {
            if i > 0 || relu_first {
                cur.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            let out = b.len();
            let mut y = crate::kernels::bias_rows(b, n);
            crate::kernels::rows_matmul(&cur, width, w, out, &mut y, threads);
            (cur, width) = (y, out);
        }
        cur
    }

    /// `[n, out]` of rows `[n, in]`: standardise, then the layers (ReLU between).
    fn run(
        layers: &[(Vec<f32>, Vec<f32>)],
        norm: &(Vec<f32>, Vec<f32>),
        x: &[f32],
        features: usize,
        threads: usize,
    ) -> Vec<f32> {
        let cur: Vec<f32> = x
            .chunks_exact(features)
            .flat_map(|row| {
                row.iter()
                    .zip(&norm.0)
                    .zip(&norm.1)
                    .map(|((v, m), s)| (v - m) * s)
            })
            .collect();
        Self::layers_from(layers, cur, features, false, threads)
    }
}

/// The inference path of either tower.
#[derive(Debug, Clone)]
enum FastTower {
    Scratch(FastScratch),
    Backbone {
        heads: FastHeads,
        net: Arc<EfficientNetLite>,
    },
}

impl FastTower {
    fn new(tower: &HouseholdImageTower) -> candle_core::Result<Self> {
        match (&tower.scratch, &tower.heads, &tower.backbone) {
            (Some(parts), _, _) => Ok(Self::Scratch(FastScratch::new(tower, parts)?)),
            (None, Some(heads), Some(net)) => Ok(Self::Backbone {
                heads: FastHeads::new(heads)?,
                net: net.clone(),
            }),
            _ => candle_core::bail!("backbone tower without its backbone"),
        }
    }

    /// `(patches [grid², embed] row-major, global [embed])`, not normalised, of one planar RGB frame
    /// `[3, S, S]` in [0, 1]; `threads` for the GEMMs.
    fn forward_frame(
        &self,
        config: &HouseholdVlConfig,
        rgb: &[f32],
        threads: usize,
    ) -> (Vec<f32>, Vec<f32>) {
        match self {
            Self::Scratch(t) => t.forward_frame(config, rgb, threads),
            Self::Backbone { heads, net } => heads.forward_frame(net, config, rgb, threads),
        }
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

/// Where a backbone tower in `household_dir` finds its backbone: `$LERNR_EFFICIENTNET`, else the
/// `efficientnet-lite0` folder beside `household_dir` (`models/efficientnet-lite0`, where
/// `scripts/fetch-efficientnet.sh` puts it).
pub fn backbone_dir(household_dir: &Path) -> PathBuf {
    match std::env::var_os("LERNR_EFFICIENTNET") {
        Some(dir) => PathBuf::from(dir),
        None => household_dir
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join("efficientnet-lite0"),
    }
}

/// Loads the backbone a config names and checks it is the file the heads were trained on.
pub fn load_backbone(household_dir: &Path, backbone: &BackboneConfig) -> Result<EfficientNetLite> {
    let dir = backbone_dir(household_dir);
    let net = EfficientNetLite::load(&dir)?;
    if let Some(want) = &backbone.sha256 {
        let got = crate::core::fsutil::sha256_file(&net.weights)?;
        if &got != want {
            return Err(Error::Weights {
                path: net.weights.clone(),
                msg: format!(
                    "sha256 {got}, but the household model's heads were trained on {want}: fetch the \
                     backbone with scripts/fetch-efficientnet.sh"
                ),
            });
        }
    }
    Ok(net)
}

/// Swaps the fine-tuned top stored with the heads (`heads`, read from `heads_file`) into the pretrained
/// backbone, if the config says it was fine-tuned ([`BackboneConfig::tuned_from_block`]).
pub fn apply_tuned_top(
    net: &mut EfficientNetLite,
    backbone: &BackboneConfig,
    heads: &VarBuilder,
    heads_file: &Path,
) -> Result<()> {
    if let Some(from) = backbone.tuned_from_block {
        net.replace_top(&heads.pp(TUNED_BACKBONE_PREFIX), from)
            .map_err(|e| Error::Weights {
                path: heads_file.into(),
                msg: format!("the fine-tuned backbone blocks {from}… do not load: {e}"),
            })?;
    }
    Ok(())
}

/// lernr's household vision-language model as a [`VisionLanguage`] backend: the trained image tower for
/// pictures (dense 8 × 8 patch features and a global embedding from one pass) and frozen all-MiniLM-L6-v2 for
/// texts. A stand-in for CLIP that is trained on simulated apartments only.
pub struct HouseholdVl {
    pub tower: HouseholdImageTower,
    pub text: MiniLmTextTower,
    fast: FastTower,
    identity: VlIdentity,
    /// Text embeddings of the labels the heads were trained on ([`crate::sim::dataset::label_prompts`]),
    /// computed on first use by [`VisionLanguage::patch_confidences`].
    labels: std::sync::OnceLock<Vec<Vec<f32>>>,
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
        let vb = super::weights::mmap_var_builder(&weights)?;
        let mut tower =
            HouseholdImageTower::new(vb.clone(), &config).map_err(|e| Error::Weights {
                path: weights.clone(),
                msg: format!("not a household image tower of this configuration: {e}"),
            })?;
        if let Some(backbone) = &config.backbone {
            let mut net = load_backbone(dir, backbone)?;
            apply_tuned_top(&mut net, backbone, &vb, &weights)?;
            tower = tower.with_backbone(Arc::new(net));
        }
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
            sha256: crate::core::fsutil::sha256_file(&weights)?,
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
            labels: std::sync::OnceLock::new(),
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
        // Frames in parallel, or one frame with parallel GEMMs — for the from-scratch CNN; the backbone's
        // many small layers run faster on one thread than split (examples/vl_speed medians: 5.2 against 7.1 ms
        // on 2 cores; splitting only layers above 2M or 8M multiply-adds: 9.1 and 7.1 ms).
        let single_frame_threads = if self.tower.config.backbone.is_some() {
            1
        } else {
            rayon::current_num_threads()
        };
        let out: Vec<(DenseFeatures, Vec<f32>)> = if frames.len() == 1 {
            vec![embed_one(&frames[0], single_frame_threads)]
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

    /// The from-scratch CNN (v2): the joint softmax with the surfaces as negatives. The backbone towers (v3):
    /// plain cosine — their patch embeddings rank objects better alone than against floor, wall and ceiling
    /// (10 eval apartments, `lernr eval --scenes 10 --seed 7000`: success 0.51 → 0.67, DTS 1.78 → 1.27 m).
    fn default_text_score(&self) -> crate::query::ScoreMode {
        if self.tower.config.backbone.is_some() {
            crate::query::ScoreMode::Cosine
        } else {
            crate::query::ScoreMode::Joint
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

    fn embed_images(&self, images: &[image::RgbImage]) -> Result<Vec<Vec<f32>>> {
        let s = self.tower.config.image_size as u32;
        let pixels: Vec<Vec<f32>> = images
            .iter()
            .map(|im| {
                let im = image::imageops::resize(im, s, s, image::imageops::FilterType::Triangle);
                crate::core::image::image_to_rgb(&im)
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

    /// Dense: its patch embeddings find objects on maps far better than its global ones splatted per frame
    /// (10 eval apartments, v5, `lernr eval --seed 7000`: success 0.72 against 0.50).
    fn default_vl_mode(&self) -> crate::map::VlMode {
        crate::map::VlMode::Dense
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
    /// [`HOUSEHOLD_LOGIT_SCALE`] · cosine ([`max_label_probability`]), for the backbone towers; 1 for v2.
    fn patch_confidences(&self, dense: &DenseFeatures) -> Result<Vec<f32>> {
        if self.patch_weighting() == PatchWeighting::Uniform {
            return Ok(vec![1.0; dense.grid_h * dense.grid_w]);
        }
        let labels = match self.labels.get() {
            Some(l) => l,
            None => {
                let prompts = crate::sim::dataset::label_prompts();
                let refs: Vec<&str> = prompts.iter().map(String::as_str).collect();
                let embedded = self.text.embed_texts(&refs)?;
                self.labels.get_or_init(|| embedded)
            }
        };
        Ok(max_label_probability(
            &dense.data,
            labels,
            HOUSEHOLD_LOGIT_SCALE,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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
