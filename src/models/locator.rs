//! The learned localizer's feature networks: two small convolutional encoders (one for the map, the key, one
//! for the query, as RNR-Map's `UConv` has a key and a query U-Net) mapping per-cell input features to the
//! features the rotated cross-correlation compares. Trained by lernr (`lernr train-locator`, feature `train`)
//! on simulated apartments; weights `models/locator/locator.safetensors` with `config.json` beside them.
//!
//! Each encoder, one source of truth in [`LocatorNetConfig`]: `h = relu(conv3×3(x))`, then for each context
//! dilation `d` `h = relu(conv3×3_d(h))`, and `y = conv3×3(h) + conv1×1(x)` (padded so that the grid keeps its
//! size), `x` `[B, in, H, W]` (in = the cell features and an observed mask;
//! zeros on unobserved cells), `y` `[B, out, H, W]`. The networks know nothing of maps or poses: grids in,
//! grids out.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{conv2d, Conv2d, Conv2dConfig, VarBuilder};
use serde::{Deserialize, Serialize};

use crate::core::error::{Error, Result};

/// Where lernr looks for the trained localizer: `models/locator/` of the crate.
pub const DEFAULT_LOCATOR_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/locator");
/// The weights file in a localizer folder.
pub const LOCATOR_WEIGHTS_FILE: &str = "locator.safetensors";
/// The config file in a localizer folder.
pub const LOCATOR_CONFIG_FILE: &str = "config.json";

/// Sizes of the localizer's encoders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocatorNetConfig {
    /// Input channels per cell (the cell features and the observed mask).
    pub in_channels: usize,
    /// Hidden width.
    pub hidden: usize,
    /// Output features per cell.
    pub out_channels: usize,
    /// Dilations of the context convolutions between the first and the last (3 × 3, `hidden` wide, each
    /// followed by a ReLU): each widens the receptive field by twice its dilation. Empty: none.
    #[serde(default)]
    pub context_dilations: Vec<usize>,
    /// Answers scoring below this are marked as low confidence: the score 90% of true queries exceed on the
    /// validation apartments, set after training.
    #[serde(default = "default_min_confidence")]
    pub min_confidence: f32,
    /// The cell size the encoders were trained on, metres (maps of another are refused).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cell_size_m: Option<f64>,
    /// SHA-256 of the RNR weights whose latents they were trained on (maps of other weights are refused).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rnr_tensors_sha256: Option<String>,
}

fn default_min_confidence() -> f32 {
    0.5
}

impl Default for LocatorNetConfig {
    fn default() -> Self {
        LocatorNetConfig {
            in_channels: 36,
            hidden: 48,
            out_channels: 32,
            context_dilations: vec![2, 4],
            min_confidence: default_min_confidence(),
            cell_size_m: None,
            rnr_tensors_sha256: None,
        }
    }
}

/// One encoder: `conv3×3 → ReLU`, the dilated context convolutions (each with a ReLU), `conv3×3`, plus a 1 × 1
/// skip from the input.
#[derive(Debug, Clone)]
pub struct CellEncoder {
    conv1: Conv2d,
    context: Vec<Conv2d>,
    conv2: Conv2d,
    skip: Conv2d,
}

impl CellEncoder {
    /// Weights `conv1`, `context0`, `context1`, … (one per context dilation), `conv2`, `skip` (each `.weight`,
    /// `.bias`) under `vb`.
    pub fn new(vb: VarBuilder, cfg: &LocatorNetConfig) -> candle_core::Result<Self> {
        let same = Conv2dConfig {
            padding: 1,
            ..Default::default()
        };
        let context = cfg
            .context_dilations
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                let dilated = Conv2dConfig {
                    padding: d,
                    dilation: d,
                    ..Default::default()
                };
                conv2d(
                    cfg.hidden,
                    cfg.hidden,
                    3,
                    dilated,
                    vb.pp(format!("context{i}")),
                )
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(CellEncoder {
            conv1: conv2d(cfg.in_channels, cfg.hidden, 3, same, vb.pp("conv1"))?,
            context,
            conv2: conv2d(cfg.hidden, cfg.out_channels, 3, same, vb.pp("conv2"))?,
            skip: conv2d(
                cfg.in_channels,
                cfg.out_channels,
                1,
                Conv2dConfig::default(),
                vb.pp("skip"),
            )?,
        })
    }
}

impl Module for CellEncoder {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = self.conv1.forward(x)?.relu()?;
        for conv in &self.context {
            h = conv.forward(&h)?.relu()?;
        }
        self.conv2.forward(&h)? + self.skip.forward(x)?
    }
}

/// The key (map) and query encoders.
#[derive(Debug, Clone)]
pub struct LocatorNet {
    pub config: LocatorNetConfig,
    /// Applied to the map's grid.
    pub key: CellEncoder,
    /// Applied to the query's grid.
    pub query: CellEncoder,
    /// Where the weights were read from (empty for a network built in memory).
    pub path: PathBuf,
}

impl LocatorNet {
    /// Weights `key.*` and `query.*` under `vb`.
    pub fn new(vb: VarBuilder, cfg: &LocatorNetConfig) -> candle_core::Result<Self> {
        Ok(LocatorNet {
            config: cfg.clone(),
            key: CellEncoder::new(vb.pp("key"), cfg)?,
            query: CellEncoder::new(vb.pp("query"), cfg)?,
            path: PathBuf::new(),
        })
    }

    /// Reads `config.json` and `locator.safetensors` (memory-mapped) from `dir`.
    pub fn load(dir: &Path) -> Result<Self> {
        let config_path = dir.join(LOCATOR_CONFIG_FILE);
        let weights = dir.join(LOCATOR_WEIGHTS_FILE);
        let text = std::fs::read_to_string(&config_path).map_err(|e| Error::io(&config_path, e))?;
        let cfg: LocatorNetConfig = serde_json::from_str(&text).map_err(|e| Error::Weights {
            path: config_path.clone(),
            msg: format!("not a localizer config: {e}"),
        })?;
        if !weights.is_file() {
            return Err(Error::Weights {
                path: weights,
                msg: "no localizer weights here (train them with lernr train-locator)".into(),
            });
        }
        // SAFETY: the file is only read, and lernr does not modify weight files while they are mapped.
        let vb =
            unsafe { VarBuilder::from_mmaped_safetensors(&[&weights], DType::F32, &Device::Cpu) }
                .map_err(|e| Error::Weights {
                path: weights.clone(),
                msg: e.to_string(),
            })?;
        let mut net = LocatorNet::new(vb, &cfg).map_err(|e| Error::Weights {
            path: weights.clone(),
            msg: format!("does not fit the config {}: {e}", config_path.display()),
        })?;
        net.path = weights;
        Ok(net)
    }

    /// [`LocatorNet::load`] from [`DEFAULT_LOCATOR_DIR`], or `None` when no weights are there.
    pub fn load_default() -> Result<Option<Self>> {
        let dir = Path::new(DEFAULT_LOCATOR_DIR);
        if !dir.join(LOCATOR_WEIGHTS_FILE).is_file() {
            return Ok(None);
        }
        Self::load(dir).map(Some)
    }
}
