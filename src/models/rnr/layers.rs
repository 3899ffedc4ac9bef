//! StyleGAN2 / GSN building blocks with equalized learning rate, as inference layers.
//!
//! Checkpoints store the *unscaled* weights; each layer multiplies them by its He constant once at load.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;

/// Gain of the fused leaky ReLU (`leaky_relu(x + b, 0.2) · √2`).
pub(crate) const LRELU_GAIN: f64 = std::f64::consts::SQRT_2;
/// Negative slope of the fused leaky ReLU.
pub(crate) const LRELU_SLOPE: f64 = 0.2;

/// `leaky_relu(x + bias, 0.2) · √2` with a per-channel bias (channel axis 1 of an NCHW tensor).
#[derive(Debug, Clone)]
pub(crate) struct FusedLeakyRelu {
    bias: Tensor,
}

impl FusedLeakyRelu {
    /// Loads `bias` `[channels]`.
    pub fn new(vb: VarBuilder, channels: usize) -> candle_core::Result<Self> {
        Ok(FusedLeakyRelu {
            bias: vb.get(channels, "bias")?.reshape((1, channels, 1, 1))?,
        })
    }
}

impl Module for FusedLeakyRelu {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let x = x.broadcast_add(&self.bias)?;
        x.maximum(&(&x * LRELU_SLOPE)?)? * LRELU_GAIN
    }
}

/// Conv2d with equalized learning rate: weight `[out, in, k, k]` scaled by `1/sqrt(in·k²)`.
#[derive(Debug, Clone)]
pub(crate) struct EqualConv2d {
    weight: Tensor,
    bias: Option<Tensor>,
    stride: usize,
    padding: usize,
}

impl EqualConv2d {
    /// Loads `weight` (and `bias` when `bias` is true).
    pub fn new(
        vb: VarBuilder,
        in_ch: usize,
        out_ch: usize,
        kernel: usize,
        stride: usize,
        padding: usize,
        bias: bool,
    ) -> candle_core::Result<Self> {
        let scale = 1.0 / ((in_ch * kernel * kernel) as f64).sqrt();
        let weight = (vb.get((out_ch, in_ch, kernel, kernel), "weight")? * scale)?;
        let bias = if bias {
            Some(vb.get(out_ch, "bias")?.reshape((1, out_ch, 1, 1))?)
        } else {
            None
        };
        Ok(EqualConv2d {
            weight,
            bias,
            stride,
            padding,
        })
    }
}

impl Module for EqualConv2d {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let y = x.conv2d(&self.weight, self.padding, self.stride, 1, 1)?;
        match &self.bias {
            Some(b) => y.broadcast_add(b),
            None => Ok(y),
        }
    }
}

/// Transposed conv2d with equalized learning rate: weight `[in, out, k, k]` scaled by `1/sqrt(in·k²)`.
#[derive(Debug, Clone)]
pub(crate) struct EqualConvTranspose2d {
    weight: Tensor,
    stride: usize,
}

impl EqualConvTranspose2d {
    /// Loads `weight` (no bias, as GSN's render blocks).
    pub fn new(
        vb: VarBuilder,
        in_ch: usize,
        out_ch: usize,
        kernel: usize,
        stride: usize,
    ) -> candle_core::Result<Self> {
        let scale = 1.0 / ((in_ch * kernel * kernel) as f64).sqrt();
        Ok(EqualConvTranspose2d {
            weight: (vb.get((in_ch, out_ch, kernel, kernel), "weight")? * scale)?,
            stride,
        })
    }
}

impl Module for EqualConvTranspose2d {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.conv_transpose2d(&self.weight, 0, 0, self.stride, 1)
    }
}

/// StyleGAN2 blur (`upfirdn2d` with up = down = 1): a depthwise 2-D FIR filter with the checkpoint's `kernel`
/// buffer (`[1,3,3,1]⊗[1,3,3,1]/64`, ×4 after upsampling), zero padding `pad` on every side.
#[derive(Debug, Clone)]
pub(crate) struct Blur {
    /// Flipped kernel, so that a correlation computes upfirdn2d's convolution.
    taps: Vec<f32>,
    size: usize,
    pad: usize,
}

impl Blur {
    /// Loads `kernel` `[k, k]`.
    pub fn new(vb: VarBuilder, size: usize, pad: usize) -> candle_core::Result<Self> {
        let k = vb
            .get((size, size), "kernel")?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let taps = (0..size * size).map(|i| k[size * size - 1 - i]).collect();
        Ok(Blur { taps, size, pad })
    }
}

impl Module for Blur {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        use rayon::prelude::*;
        let (b, c, h, w) = x.dims4()?;
        let (p, k) = (self.pad, self.size);
        let (oh, ow) = (h + 2 * p + 1 - k, w + 2 * p + 1 - k);
        let data = x.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        let mut out = vec![0f32; b * c * oh * ow];
        out.par_chunks_mut(oh * ow)
            .zip(data.par_chunks(h * w))
            .for_each(|(dst, src)| {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut acc = 0f32;
                        for ky in 0..k {
                            let iy = oy + ky;
                            if iy < p || iy >= h + p {
                                continue;
                            }
                            let row = &src[(iy - p) * w..(iy - p + 1) * w];
                            for kx in 0..k {
                                let ix = ox + kx;
                                if ix < p || ix >= w + p {
                                    continue;
                                }
                                acc += self.taps[ky * k + kx] * row[ix - p];
                            }
                        }
                        dst[oy * ow + ox] = acc;
                    }
                }
            });
        Tensor::from_vec(out, (b, c, oh, ow), x.device())
    }
}
