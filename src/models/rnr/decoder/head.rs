//! The render head: features of the marched rays to RGB.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;

#[allow(unused_imports)]
use super::*;
use crate::models::rnr::layers::{Blur, EqualConv2d, EqualConvTranspose2d, FusedLeakyRelu};
use crate::models::rnr::{RnrConfig, RnrVariant};

/// The large model's per-pixel render MLP: `Linear(128→64) → ReLU → Linear(64→3) → sigmoid`.
#[derive(Debug, Clone)]
pub struct RenderMlp {
    fc0: candle_nn::Linear,
    fc2: candle_nn::Linear,
}

/// The small model's `RenderNet2d` (one `ConvRenderBlock2d`, blur mode, not deep).
#[derive(Debug, Clone)]
pub struct RenderNet2d {
    conv: EqualConvTranspose2d,
    blur: Blur,
    activation: FusedLeakyRelu,
    to_rgb: EqualConv2d,
}

/// Features → RGB.
#[derive(Debug, Clone)]
pub enum RenderHead {
    Mlp(RenderMlp),
    Net2d(RenderNet2d),
}

impl RenderHead {
    /// Loads the head of the configured variant (prefix `texture_net`).
    pub fn new(vb: VarBuilder, cfg: &RnrConfig) -> candle_core::Result<Self> {
        let ch = cfg.mlp_channels;
        Ok(match cfg.variant {
            RnrVariant::Large => RenderHead::Mlp(RenderMlp {
                fc0: candle_nn::linear(ch, ch / 2, vb.pp("fc.0"))?,
                fc2: candle_nn::linear(ch / 2, 3, vb.pp("fc.2"))?,
            }),
            RnrVariant::Small => {
                let b = vb.pp("render_blocks.0");
                let out = ch / 2;
                RenderHead::Net2d(RenderNet2d {
                    conv: EqualConvTranspose2d::new(b.pp("conv"), ch, out, 3, 2)?,
                    blur: Blur::new(b.pp("blur"), 4, 1)?,
                    activation: FusedLeakyRelu::new(b.pp("activation"), out)?,
                    to_rgb: EqualConv2d::new(b.pp("toRGB"), out, 3, 3, 1, 1, true)?,
                })
            }
        })
    }

    /// RGB `[3, H', W']` in [0, 1] from features `[C, H, W]` (H' = H for the MLP, 2H for `RenderNet2d`).
    pub fn forward(&self, features_chw: &Tensor) -> candle_core::Result<Tensor> {
        match self {
            RenderHead::Mlp(m) => {
                let (c, h, w) = features_chw.dims3()?;
                let x = features_chw.reshape((c, h * w))?.t()?;
                let y = m.fc2.forward(&m.fc0.forward(&x)?.relu()?)?;
                candle_nn::ops::sigmoid(&y)?.t()?.reshape((3, h, w))
            }
            RenderHead::Net2d(r) => {
                let x = features_chw.unsqueeze(0)?;
                let x = r.blur.forward(&r.conv.forward(&x)?)?;
                let x = r.activation.forward(&x)?;
                let rgb = r.to_rgb.forward(&x)?;
                candle_nn::ops::sigmoid(&rgb)?.squeeze(0)
            }
        }
    }
}
