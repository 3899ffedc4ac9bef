//! The RNR-Map autoencoder as a whole: configuration (one source of truth for every constant), weight
//! loading, and the two published variants.

use std::path::{Path, PathBuf};

use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use self::checkpoint::{load_tensors, WeightsInfo};
use self::decoder::{NerfMlp, RenderHead};
use self::encoder::RnrEncoder;
use crate::core::error::{Error, Result};

pub mod checkpoint;

/// Environment variable naming the default RNR-Map weights file.
pub(crate) const WEIGHTS_ENV: &str = "LERNR_RNR_WEIGHTS";

/// Where lernr looks for the RNR-Map weights when none are named, after [`WEIGHTS_ENV`], relative to the
/// working directory (`scripts/setup.sh` puts them there).
pub(crate) const DEFAULT_WEIGHTS: [&str; 2] = [
    "models/rnr/autoenc_large.safetensors",
    "models/rnr/autoenc_large.ckpt",
];

/// The RNR-Map weights to load: `given`, else `$LERNR_RNR_WEIGHTS`, else the first of `DEFAULT_WEIGHTS`
/// that exists; [`Error::WeightsNotFound`] when there are none.
pub fn find_weights(given: Option<PathBuf>) -> Result<PathBuf> {
    if let Some(p) = given {
        return Ok(p);
    }
    if let Some(p) = std::env::var_os(WEIGHTS_ENV) {
        return Ok(PathBuf::from(p));
    }
    DEFAULT_WEIGHTS
        .iter()
        .map(PathBuf::from)
        .find(|p| p.is_file())
        .ok_or(Error::WeightsNotFound { env: WEIGHTS_ENV })
}
pub mod decoder;
pub mod encoder;
pub mod layers;

/// Which published RNR-Map autoencoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RnrVariant {
    /// `autoenc_large.ckpt`: 128 px input, 64 × 64 latents, per-pixel RGB MLP head.
    Large,
    /// `autoenc_small.ckpt`: 64 px input, 32 × 32 latents, GSN `RenderNet2d` (2× upsampling) head.
    Small,
}

/// Every constant of the RNR-Map networks and their camera/map conventions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RnrConfig {
    pub variant: RnrVariant,
    /// Encoder input side, pixels (RNR `img_res`).
    pub img_res: usize,
    /// Encoder input channels: R, G, B, normalised depth.
    pub encoder_in_channels: usize,
    /// Encoder width (`ch_mul`).
    pub encoder_channels: usize,
    /// Encoder width after the down block (`ch_max`).
    pub encoder_max_channels: usize,
    /// Latent code size (`w_ch`, `z_dim`).
    pub latent_dim: usize,
    /// Depth that normalised depth 1.0 stands for, metres (Habitat's max depth).
    pub depth_max_m: f64,
    /// Default render (ray grid) side, pixels (`nerf_res`).
    pub nerf_res: usize,
    /// NeRF MLP depth before the heads.
    pub mlp_layers: usize,
    /// NeRF MLP width.
    pub mlp_channels: usize,
    /// Layer that re-reads the encoded coordinates.
    pub mlp_skip_layer: usize,
    /// Positional-encoding frequencies for coordinates and view directions.
    pub omega_coord: usize,
    pub omega_dir: usize,
    /// Samples per ray, uniformly on `[near_m, far_m]` (planar depth).
    pub samples_per_ray: usize,
    pub near_m: f64,
    pub far_m: f64,
    /// Cell size the decoder was trained with, metres (local coordinates are per cell of this size).
    pub trained_cell_size_m: f64,
    /// Half the trained map side, metres: global `y` enters the MLP as `y / trained_half_extent_m`.
    pub trained_half_extent_m: f64,
}

impl RnrConfig {
    /// The configuration of a published variant.
    pub(crate) fn for_variant(variant: RnrVariant) -> Self {
        let (img_res, nerf_res) = match variant {
            RnrVariant::Large => (128, 64),
            RnrVariant::Small => (64, 32),
        };
        RnrConfig {
            variant,
            img_res,
            encoder_in_channels: 4,
            encoder_channels: 64,
            encoder_max_channels: 128,
            latent_dim: 32,
            depth_max_m: 10.0,
            nerf_res,
            mlp_layers: 8,
            mlp_channels: 128,
            mlp_skip_layer: 4,
            omega_coord: 10,
            omega_dir: 4,
            samples_per_ray: 64,
            near_m: 0.0,
            far_m: 8.0,
            trained_cell_size_m: 0.25,
            trained_half_extent_m: 16.0,
        }
    }

    /// Encoder output side (`img_res / 2`).
    pub fn latent_res(&self) -> usize {
        self.img_res / 2
    }

    /// Side of the RGB image rendered from a ray grid of side `rays`.
    pub fn rgb_res(&self, rays: usize) -> usize {
        match self.variant {
            RnrVariant::Large => rays,
            RnrVariant::Small => 2 * rays,
        }
    }
}

/// The loaded autoencoder: encoder, NeRF MLP and RGB head.
pub struct RnrModel {
    pub config: RnrConfig,
    pub encoder: RnrEncoder,
    pub mlp: NerfMlp,
    pub head: RenderHead,
    pub weights: WeightsInfo,
}

impl RnrModel {
    /// Loads an RNR-Map autoencoder from a PyTorch checkpoint (`autoenc_large.ckpt`, `autoenc_small.ckpt`)
    /// or from safetensors written by `lernr convert`. The variant is recognised from the tensors.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let (tensors, weights) = load_tensors(path)?;
        let variant = if tensors.contains_key("texture_net.fc.0.weight") {
            RnrVariant::Large
        } else if tensors.contains_key("texture_net.render_blocks.0.conv.weight") {
            RnrVariant::Small
        } else {
            return Err(Error::Weights {
                path: path.into(),
                msg: "not an RNR-Map autoencoder: neither texture_net.fc.0.weight (large) nor \
                      texture_net.render_blocks.0.conv.weight (small) is present"
                    .into(),
            });
        };
        let config = RnrConfig::for_variant(variant);
        let vb =
            VarBuilder::from_tensors(tensors, candle_core::DType::F32, &candle_core::Device::Cpu);
        let wrap = |e: candle_core::Error| Error::Weights {
            path: PathBuf::from(path),
            msg: e.to_string(),
        };
        let encoder = RnrEncoder::new(vb.pp("encoder"), &config).map_err(wrap)?;
        let mlp = NerfMlp::new(vb.pp("generator.local_generator"), &config).map_err(wrap)?;
        let head = RenderHead::new(vb.pp("texture_net"), &config).map_err(wrap)?;
        Ok(RnrModel {
            config,
            encoder,
            mlp,
            head,
            weights: WeightsInfo {
                variant: Some(variant),
                ..weights
            },
        })
    }
}
