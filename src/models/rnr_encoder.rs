//! The RNR-Map encoder: RGB-D frame → grid of 32-d pixel latents at half resolution.
//!
//! `conv_in (3×3, 4→64) → ConvResBlock2d(64→128, downsample) → conv_out (1×1, 128→32)`, StyleGAN2 layers
//! with equalized learning rate (RNR-Map `gsn/common/encoder.py`). [`RnrEncoder::forward`] returns the raw
//! output; [`RnrEncoder::encode`] L2-normalises every pixel latent over channels as `embed_obs` does.

use candle_core::{Module, Tensor, D};
use candle_nn::VarBuilder;

use super::layers::{Blur, EqualConv2d, FusedLeakyRelu};
use super::rnr::RnrConfig;

/// `EqualConv2d (+ blur before a stride-2 conv) + FusedLeakyReLU`: GSN's `ConvLayer2d`.
#[derive(Debug, Clone)]
struct ConvLayer {
    blur: Option<Blur>,
    conv: EqualConv2d,
    act: Option<FusedLeakyRelu>,
}

impl ConvLayer {
    /// Same-resolution conv: `vb.0` conv, `vb.1` activation (when `activate`).
    fn plain(vb: VarBuilder, in_ch: usize, out_ch: usize, k: usize, activate: bool) -> candle_core::Result<Self> {
        let conv = EqualConv2d::new(vb.pp("0"), in_ch, out_ch, k, 1, k / 2, !activate)?;
        let act = if activate {
            Some(FusedLeakyRelu::new(vb.pp("1"), out_ch)?)
        } else {
            None
        };
        Ok(ConvLayer { blur: None, conv, act })
    }

    /// Blur then stride-2 conv: `vb.0` blur, `vb.1` conv, `vb.2` activation (when `activate`).
    /// Blur padding `p = (4 - 2) + (k - 1)` split evenly, as GSN.
    fn downsample(vb: VarBuilder, in_ch: usize, out_ch: usize, k: usize, activate: bool) -> candle_core::Result<Self> {
        let pad = (2 + (k - 1)) / 2;
        let blur = Blur::new(vb.pp("0"), 4, pad)?;
        let conv = EqualConv2d::new(vb.pp("1"), in_ch, out_ch, k, 2, 0, false)?;
        let act = if activate {
            Some(FusedLeakyRelu::new(vb.pp("2"), out_ch)?)
        } else {
            None
        };
        Ok(ConvLayer {
            blur: Some(blur),
            conv,
            act,
        })
    }
}

impl Module for ConvLayer {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let x = match &self.blur {
            Some(b) => b.forward(x)?,
            None => x.clone(),
        };
        let x = self.conv.forward(&x)?;
        match &self.act {
            Some(a) => a.forward(&x),
            None => Ok(x),
        }
    }
}

/// The RNR-Map encoder (`encoder.*` in the checkpoints).
#[derive(Debug, Clone)]
pub struct RnrEncoder {
    conv_in: ConvLayer,
    res_conv1: ConvLayer,
    res_conv2: ConvLayer,
    res_skip: ConvLayer,
    conv_out: ConvLayer,
    in_res: usize,
}

impl RnrEncoder {
    /// Loads the encoder from `vb` (prefix `encoder`).
    pub fn new(vb: VarBuilder, cfg: &RnrConfig) -> candle_core::Result<Self> {
        let (c_in, c_mid, c_max, c_out) = (
            cfg.encoder_in_channels,
            cfg.encoder_channels,
            cfg.encoder_max_channels,
            cfg.latent_dim,
        );
        let block = vb.pp("layers.0");
        Ok(RnrEncoder {
            conv_in: ConvLayer::plain(vb.pp("conv_in"), c_in, c_mid, 3, true)?,
            res_conv1: ConvLayer::plain(block.pp("conv1"), c_mid, c_mid, 3, true)?,
            res_conv2: ConvLayer::downsample(block.pp("conv2"), c_mid, c_max, 3, true)?,
            res_skip: ConvLayer::downsample(block.pp("skip"), c_mid, c_max, 1, false)?,
            conv_out: ConvLayer::plain(vb.pp("conv_out"), c_max, c_out, 1, false)?,
            in_res: cfg.img_res,
        })
    }

    /// Input resolution (pixels per side) the encoder expects.
    pub fn input_resolution(&self) -> usize {
        self.in_res
    }

    /// Raw encoder output `[B, 32, H/2, W/2]` of `[B, 4, H, W]` input (`R, G, B` in [0, 1], depth / 10 m).
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.conv_in.forward(x)?;
        let main = self.res_conv2.forward(&self.res_conv1.forward(&h)?)?;
        let skip = self.res_skip.forward(&h)?;
        let h = ((main + skip)? * std::f64::consts::FRAC_1_SQRT_2)?;
        self.conv_out.forward(&h)
    }

    /// Unit-norm pixel latents `[B, 32, H/2, W/2]` (`F.normalize` over channels, eps 1e-12).
    pub fn encode(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let raw = self.forward(x)?;
        let norm = raw.sqr()?.sum_keepdim(1)?.sqrt()?.maximum(1e-12)?;
        raw.broadcast_div(&norm)
    }
}

/// L2-normalises `[.., C]` rows (used where latents are laid out channel-last).
pub fn l2_normalize_last(x: &Tensor) -> candle_core::Result<Tensor> {
    let norm = x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?.maximum(1e-12)?;
    x.broadcast_div(&norm)
}
