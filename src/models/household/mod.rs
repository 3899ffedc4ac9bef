//! The image tower of lernr's household vision-language model: a small CNN mapping an RGB frame to a grid of
//! patch embeddings and a global embedding in the all-MiniLM-L6-v2 text space (384-d), so words and pictures
//! can be compared. The weights are trained by lernr on simulated frames through [`HouseholdImageTower::forward`]
//! (candle, differentiable); [`crate::vl::household::HouseholdVl`] embeds frames with the same network on the project's SIMD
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

mod fast;

pub(crate) use fast::FastTower;

use super::efficientnet_lite::EfficientNetLite;
use crate::core::error::{Error, Result};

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

impl HouseholdVlConfig {
    /// SHA-256 (hex) of the config as canonical JSON (serde's field order, no whitespace): two configs that
    /// load the same weights into different networks (e.g. another global pooling) differ here.
    pub fn sha256(&self) -> Result<String> {
        use sha2::Digest;
        let json = serde_json::to_vec(self)
            .map_err(|e| Error::Serialization(format!("household VL config: {e}")))?;
        Ok(format!("{:x}", sha2::Sha256::digest(&json)))
    }

    /// Reads a config JSON file.
    pub fn from_json_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let config: Self = serde_json::from_str(&text).map_err(|e| Error::Weights {
            path: path.into(),
            msg: format!("not a household VL config: {e}"),
        })?;
        config.validate().map_err(|e| Error::Weights {
            path: path.into(),
            msg: e.to_string(),
        })?;
        Ok(config)
    }

    /// Checks what [`HouseholdImageTower::new`] needs of the config (a known backbone, or as many strides as
    /// channel widths), so that a bad config file reads as one and not as a failed tensor operation.
    pub fn validate(&self) -> Result<()> {
        match &self.backbone {
            Some(b) if b.name != "efficientnet-lite0" => Err(Error::Config(format!(
                "household VL config: unknown backbone {:?} (known: efficientnet-lite0)",
                b.name
            ))),
            Some(_) => Ok(()),
            None if self.channels.len() != self.strides.len() || self.channels.is_empty() => {
                Err(Error::Config(format!(
                    "household VL config: channels ({}) and strides ({}) must have the same, non-zero length",
                    self.channels.len(),
                    self.strides.len()
                )))
            }
            None => Ok(()),
        }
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
