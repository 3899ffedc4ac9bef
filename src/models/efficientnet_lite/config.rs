//! EfficientNet-Lite's architecture: blocks, widths and strides.

#[allow(unused_imports)]
use super::*;

/// Where `scripts/fetch-efficientnet.sh` puts the weights (ignored by git).
pub const DEFAULT_EFFICIENTNET_DIR: &str = "models/efficientnet-lite0";

/// One inverted-residual (MBConv) block: 1 × 1 expansion (absent for ratio 1), `kernel × kernel` depthwise
/// convolution of `stride`, 1 × 1 projection; residual when stride 1 and the width is kept.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockSpec {
    pub expand_ratio: usize,
    pub kernel: usize,
    pub stride: usize,
    pub out_channels: usize,
}

/// Architecture of an EfficientNet-Lite network.
#[derive(Debug, Clone, PartialEq)]
pub struct EfficientNetLiteConfig {
    pub stem_channels: usize,
    pub blocks: Vec<BlockSpec>,
    pub head_channels: usize,
    /// Batch-norm epsilon (TensorFlow's 1e-3).
    pub bn_eps: f32,
    /// Input normalisation of RGB in [0, 1]: `(x − mean) / std` (TensorFlow Lite models: 127/255, 128/255).
    pub pixel_mean: f32,
    pub pixel_std: f32,
    /// ImageNet classes of the classifier (`_fc`), loaded only if present.
    pub num_classes: usize,
}

impl EfficientNetLiteConfig {
    /// EfficientNet-Lite0: 16 blocks in 7 stages (width multiplier 1.0, depth 1.0).
    pub fn lite0() -> Self {
        let stage = |n: usize, e: usize, k: usize, s: usize, c: usize| {
            (0..n).map(move |i| BlockSpec {
                expand_ratio: e,
                kernel: k,
                stride: if i == 0 { s } else { 1 },
                out_channels: c,
            })
        };
        let blocks = stage(1, 1, 3, 1, 16)
            .chain(stage(2, 6, 3, 2, 24))
            .chain(stage(2, 6, 5, 2, 40))
            .chain(stage(3, 6, 3, 2, 80))
            .chain(stage(3, 6, 5, 1, 112))
            .chain(stage(4, 6, 5, 2, 192))
            .chain(stage(1, 6, 3, 1, 320))
            .collect();
        Self {
            stem_channels: 32,
            blocks,
            head_channels: 1280,
            bn_eps: 1e-3,
            pixel_mean: 127.0 / 255.0,
            pixel_std: 128.0 / 255.0,
            num_classes: 1000,
        }
    }

    /// Channels after block `i`.
    pub(crate) fn channels_after(&self, block: usize) -> usize {
        self.blocks[block].out_channels
    }

    /// Total stride after block `i` (the stem halves the input).
    #[cfg_attr(not(feature = "train"), allow(dead_code))] // training and tests
    pub(crate) fn stride_after(&self, block: usize) -> usize {
        2 * self.blocks[..=block]
            .iter()
            .map(|b| b.stride)
            .product::<usize>()
    }
}
