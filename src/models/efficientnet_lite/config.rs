//! EfficientNet-Lite's architecture: blocks, widths and strides.

#[allow(unused_imports)]
use super::*;

/// Where `scripts/fetch-efficientnet.sh` puts the weights (ignored by git).
pub const DEFAULT_EFFICIENTNET_DIR: &str = "models/efficientnet-lite0";

/// The backbone names lernr knows (`EfficientNetLiteConfig::by_name`), each fetched by
/// `scripts/fetch-efficientnet.sh --variant lite0|lite1|lite2` into `models/<name>`.
pub const EFFICIENTNET_LITE_NAMES: [&str; 3] = [
    "efficientnet-lite0",
    "efficientnet-lite1",
    "efficientnet-lite2",
];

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
        Self::scaled(1.0, 1.0)
    }

    /// EfficientNet-Lite1: Lite0's widths, 21 blocks (depth multiplier 1.1); ImageNet top-1 76.7 % at 240 px
    /// against Lite0's 75.1 % at 224 (Tan & Le's table for the Lite family).
    pub fn lite1() -> Self {
        Self::scaled(1.0, 1.1)
    }

    /// EfficientNet-Lite2: 21 blocks, widths × 1.1 (16, 24, 48, 88, 120, 208, 352; depth 1.2); ImageNet top-1
    /// 77.6 % at 260 px.
    pub fn lite2() -> Self {
        Self::scaled(1.1, 1.2)
    }

    /// The variant a backbone name asks for: `"efficientnet-lite0"`, `"-lite1"` or `"-lite2"` (the ones whose
    /// pretrained weights `scripts/fetch-efficientnet.sh --variant …` fetches).
    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "efficientnet-lite0" => Some(Self::lite0()),
            "efficientnet-lite1" => Some(Self::lite1()),
            "efficientnet-lite2" => Some(Self::lite2()),
            _ => None,
        }
    }

    /// [`Self::by_name`], or an error that names the known variants.
    pub fn named(name: &str) -> crate::core::error::Result<Self> {
        Self::by_name(name).ok_or_else(|| {
            crate::core::error::Error::Config(format!(
                "unknown backbone {name:?} (known: {})",
                EFFICIENTNET_LITE_NAMES.join(", ")
            ))
        })
    }

    /// Lite0's seven stages scaled as TensorFlow's `efficientnet_lite_builder` scales them: every stage's
    /// width × `width` rounded to a multiple of 8 (never more than 10 % down), the repeats of the inner five
    /// stages × `depth` rounded up; the stem (32), the first and last stages' repeats and the head (1280) fixed
    /// (the Lite family's `fix_head_stem`).
    fn scaled(width: f64, depth: f64) -> Self {
        // (repeats, expansion, kernel, stride, output channels) of Lite0.
        const STAGES: [(usize, usize, usize, usize, usize); 7] = [
            (1, 1, 3, 1, 16),
            (2, 6, 3, 2, 24),
            (2, 6, 5, 2, 40),
            (3, 6, 3, 2, 80),
            (3, 6, 5, 1, 112),
            (4, 6, 5, 2, 192),
            (1, 6, 3, 1, 320),
        ];
        let round_filters = |c: usize| {
            let scaled = c as f64 * width;
            let mut rounded = (((scaled + 4.0) as usize) / 8 * 8).max(8);
            if (rounded as f64) < 0.9 * scaled {
                rounded += 8;
            }
            rounded
        };
        let mut blocks = Vec::new();
        for (i, &(n, e, k, s, c)) in STAGES.iter().enumerate() {
            let repeats = if i == 0 || i == STAGES.len() - 1 {
                n
            } else {
                (depth * n as f64).ceil() as usize
            };
            blocks.extend((0..repeats).map(|j| BlockSpec {
                expand_ratio: e,
                kernel: k,
                stride: if j == 0 { s } else { 1 },
                out_channels: round_filters(c),
            }));
        }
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

    /// The last block at total stride 16 (the end of the fifth stage: the per-patch tap of the household
    /// model's heads; Lite0: block 10, Lite1 / Lite2: block 14).
    pub fn last_stride16_block(&self) -> usize {
        (0..self.blocks.len())
            .rev()
            .find(|&b| self.stride_after(b) == 16)
            .expect("EfficientNet-Lite reaches stride 16")
    }

    /// Channels after block `i`.
    pub(crate) fn channels_after(&self, block: usize) -> usize {
        self.blocks[block].out_channels
    }

    /// Total stride after block `i` (the stem halves the input).
    pub(crate) fn stride_after(&self, block: usize) -> usize {
        2 * self.blocks[..=block]
            .iter()
            .map(|b| b.stride)
            .product::<usize>()
    }
}
