//! The household model's architecture (one source of truth) and where its files are.

use serde::{Deserialize, Serialize};

use crate::models::efficientnet_lite::EfficientNetLiteConfig;

#[allow(unused_imports)]
use super::*;

/// Where lernr's trained image tower lives (committed): `image_tower.safetensors` + `config.json`.
pub const DEFAULT_HOUSEHOLD_DIR: &str = "models/household-vl";
/// Inverse temperature of the cosine softmaxes the model is trained with (and queried with).
pub(crate) const HOUSEHOLD_LOGIT_SCALE: f32 = 20.0;
/// Default negative prompts of queries with this model.
pub(crate) const HOUSEHOLD_NEGATIVES: [&str; 3] = ["the floor", "the wall", "the ceiling"];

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
    /// (`HouseholdVlConfig::pooling_weights`), instead of their plain mean — an object crop's class is the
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
    /// `"efficientnet-lite0"`, `"efficientnet-lite1"` or `"efficientnet-lite2"`
    /// (`crate::models::efficientnet_lite::EFFICIENTNET_LITE_NAMES`).
    pub name: String,
    /// The block whose output (stride 16: one vector per patch) joins the head features.
    pub tap_block: usize,
    /// Hidden width of both heads' two-layer MLP (0: linear heads).
    pub head_hidden: usize,
    /// SHA-256 of the backbone's `model.safetensors` the heads were trained on (checked at load).
    pub sha256: Option<String>,
    /// Blocks from this one on and the head convolution were fine-tuned with the heads: their folded weights
    /// are in the heads file (`backbone.blocks.{i}.…`, `backbone.head.…`; see
    /// `EfficientNetLite::top_tensors`) and replace the pretrained ones at load. Absent: the backbone is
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
        Self::efficientnet_lite("efficientnet-lite0", head_hidden, sha256)
            .expect("EfficientNet-Lite0 is a known backbone")
    }

    /// The same heads on the EfficientNet-Lite variant `name` (`EFFICIENTNET_LITE_NAMES`): the tap is its last
    /// block at stride 16 (Lite1 / Lite2: block 14, 112 / 120 channels).
    pub fn efficientnet_lite(
        name: &str,
        head_hidden: usize,
        sha256: Option<String>,
    ) -> crate::core::error::Result<Self> {
        let lite = EfficientNetLiteConfig::named(name)?;
        Ok(Self {
            backbone: Some(BackboneConfig {
                name: name.into(),
                tap_block: lite.last_stride16_block(),
                head_hidden,
                sha256,
                tuned_from_block: None,
            }),
            ..Self::default()
        })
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
        match &self.backbone {
            Some(b) => {
                let lite = EfficientNetLiteConfig::by_name(&b.name)
                    .unwrap_or_else(EfficientNetLiteConfig::lite0);
                lite.channels_after(b.tap_block) + lite.head_channels
            }
            None => 0,
        }
    }

    /// Weights of the global pooling over the `grid × grid` last features (row-major, summing to 1): equal
    /// without [`Self::centre_pooling_sigma_patches`], else `exp(−r² / 2σ²)` of each patch centre's distance
    /// `r` (patches) from the grid's centre, normalised.
    pub(crate) fn pooling_weights(&self) -> Vec<f32> {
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
