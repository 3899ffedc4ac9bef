//! Convolutions with their batch norms folded in, as the inference path runs them.

use candle_nn::VarBuilder;
use rayon::prelude::*;

#[allow(unused_imports)]
use super::*;
use crate::kernels::{bias_rows, rows_matmul, ConvKernel, Epilogue, PARALLEL_MIN_MACS};

/// Largest depthwise kernel supported, in taps (7 × 7; EfficientNet-Lite uses 3 × 3 and 5 × 5).
pub(super) const MAX_DEPTHWISE_TAPS: usize = 49;

/// A convolution with its batch norm folded in.
#[derive(Debug, Clone)]
pub(super) struct FoldedConv {
    /// `[out, in, k, k]` row-major; 1 × 1: `[in, out]` (in-major, for [`rows_matmul`]); depthwise:
    /// `[k·k, channels]` (tap-major).
    pub(super) weight: Vec<f32>,
    pub(super) bias: Vec<f32>,
    pub(super) out_ch: usize,
    pub(super) in_ch: usize,
    pub(super) k: usize,
    pub(super) stride: usize,
    pub(super) depthwise: bool,
    /// For dense `k × k` convolutions (k > 1): the folded weights as a GEMM kernel.
    pub(super) kernel: Option<ConvKernel>,
}

impl FoldedConv {
    pub(super) fn load(
        vb: &VarBuilder,
        conv: &str,
        bn: &str,
        shape: (usize, usize, usize, usize),
        stride: usize,
        eps: f32,
    ) -> candle_core::Result<Self> {
        let (out_ch, in_per_group, k, _) = shape;
        let flat = |t: candle_core::Tensor| t.flatten_all()?.to_vec1::<f32>();
        let mut weight = flat(vb.get(shape, &format!("{conv}.weight"))?)?;
        let gamma = flat(vb.get(out_ch, &format!("{bn}.weight"))?)?;
        let beta = flat(vb.get(out_ch, &format!("{bn}.bias"))?)?;
        let mean = flat(vb.get(out_ch, &format!("{bn}.running_mean"))?)?;
        let var = flat(vb.get(out_ch, &format!("{bn}.running_var"))?)?;
        let per_out = weight.len() / out_ch;
        let mut bias = vec![0f32; out_ch];
        for o in 0..out_ch {
            let scale = gamma[o] / (var[o] + eps).sqrt();
            weight[o * per_out..(o + 1) * per_out]
                .iter_mut()
                .for_each(|w| *w *= scale);
            bias[o] = beta[o] - mean[o] * scale;
        }
        let depthwise = conv.ends_with("_depthwise_conv");
        if depthwise && k * k > MAX_DEPTHWISE_TAPS {
            return Err(candle_core::Error::Msg(format!(
                "{conv}: depthwise kernels up to 7 × 7 are supported, got {k} × {k}"
            )));
        }
        if depthwise {
            // [channels, k, k] → [k·k, channels]: one contiguous row of channel weights per tap.
            let kk = k * k;
            let mut taps = vec![0f32; weight.len()];
            for c in 0..out_ch {
                for t in 0..kk {
                    taps[t * out_ch + c] = weight[c * kk + t];
                }
            }
            weight = taps;
        }
        let kernel =
            (!depthwise && k > 1).then(|| ConvKernel::new(&weight, out_ch, in_per_group, k));
        if !depthwise && k == 1 {
            weight = crate::kernels::in_major(&weight, out_ch, in_per_group);
        }
        Ok(Self {
            weight,
            bias,
            out_ch,
            in_ch: if depthwise { out_ch } else { in_per_group },
            k,
            stride,
            depthwise,
            kernel,
        })
    }

    /// A 1 × 1 or depthwise convolution from already folded weights in the stored layouts (1 × 1: `[in, out]`,
    /// depthwise: `[k·k, channels]`), e.g. fine-tuned ones ([`EfficientNetLite::replace_top`]).
    pub(super) fn from_folded(
        weight: Vec<f32>,
        bias: Vec<f32>,
        k: usize,
        stride: usize,
        depthwise: bool,
    ) -> Self {
        let out_ch = bias.len();
        let in_ch = if depthwise {
            out_ch
        } else {
            weight.len() / out_ch.max(1)
        };
        Self {
            weight,
            bias,
            out_ch,
            in_ch,
            k,
            stride,
            depthwise,
            kernel: None,
        }
    }

    /// Stored shape of the weight of a 1 × 1 (`[in, out]`) or depthwise (`[k·k, channels]`) convolution.
    pub(super) fn stored_shape(&self) -> Vec<usize> {
        if self.depthwise {
            vec![self.k * self.k, self.out_ch]
        } else {
            vec![self.in_ch, self.out_ch]
        }
    }

    /// TensorFlow "same" padding before the first row/column, and the output side, for an input side `n`.
    pub(super) fn same_padding(&self, n: usize) -> (usize, usize) {
        let out = n.div_ceil(self.stride);
        let total = ((out - 1) * self.stride + self.k).saturating_sub(n);
        (total / 2, out)
    }

    /// Applies the convolution (plus bias, optionally ReLU6) to an interleaved `[h, w, in]` map (the stem:
    /// planar `[3, h, w]`); returns the interleaved `[oh, ow, out]` map.
    pub(super) fn forward(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        relu6: bool,
        threads: usize,
    ) -> (Vec<f32>, usize, usize) {
        if self.depthwise {
            // Bias and clamp folded into the register blocks.
            return self.depthwise_with(DepthwiseKernel::best(), x, h, w, relu6, threads);
        }
        let (mut y, oh, ow) = if self.k == 1 && self.stride == 1 {
            let mut y = bias_rows(&self.bias, h * w);
            rows_matmul(x, self.in_ch, &self.weight, self.out_ch, &mut y, threads);
            (y, h, w)
        } else {
            self.dense(x, h, w, threads)
        };
        if relu6 {
            y.iter_mut().for_each(|v| *v = v.clamp(0.0, 6.0));
        }
        (y, oh, ow)
    }

    /// Depthwise `k × k` convolution of an interleaved map with `kernel`'s instructions: per output pixel and
    /// block of channels, the taps accumulate in registers and the block is stored once (bias and ReLU6
    /// included); output rows in parallel.
    pub(super) fn depthwise_with(
        &self,
        kernel: DepthwiseKernel,
        x: &[f32],
        h: usize,
        w: usize,
        relu6: bool,
        threads: usize,
    ) -> (Vec<f32>, usize, usize) {
        let (k, s, c) = (self.k, self.stride, self.out_ch);
        let (pad_y, oh) = self.same_padding(h);
        let (pad_x, ow) = self.same_padding(w);
        let mut y = vec![0f32; oh * ow * c];
        let run = DepthwiseRun {
            k,
            stride: s,
            channels: c,
            h,
            w,
            pad_y,
            pad_x,
            taps: &self.weight,
            bias: &self.bias,
            x,
            relu6,
        };
        let row = |(oy, out): (usize, &mut [f32])| kernel.row(&run, oy, out);
        if threads > 1 && oh > 1 && oh * ow * c * k * k >= PARALLEL_MIN_MACS {
            y.par_chunks_mut(ow * c).enumerate().for_each(row);
        } else {
            y.chunks_mut(ow * c).enumerate().for_each(row);
        }
        (y, oh, ow)
    }

    /// Dense `k × k` convolution (the stem) of a planar `[in, h, w]` input, plus bias: zero-padded the TensorFlow
    /// way into a buffer that needs no further padding, then [`ConvKernel`]'s GEMM.
    fn dense(&self, x: &[f32], h: usize, w: usize, threads: usize) -> (Vec<f32>, usize, usize) {
        let (k, s, cin) = (self.k, self.stride, self.in_ch);
        let (pad_y, oh) = self.same_padding(h);
        let (pad_x, ow) = self.same_padding(w);
        let (hp, wp) = ((oh - 1) * s + k, (ow - 1) * s + k);
        let mut xp = vec![0f32; cin * hp * wp];
        for c in 0..cin {
            for y in 0..h.min(hp - pad_y) {
                let src = &x[(c * h + y) * w..(c * h + y) * w + w.min(wp - pad_x)];
                let dst = (c * hp + y + pad_y) * wp + pad_x;
                xp[dst..dst + src.len()].copy_from_slice(src);
            }
        }
        let kernel = self
            .kernel
            .as_ref()
            .expect("dense convolutions keep a kernel");
        let (planar, yh, yw) = kernel.forward(&xp, hp, wp, s, 0, threads, Epilogue::IDENTITY);
        debug_assert_eq!((yh, yw), (oh, ow));
        // Planar → interleaved, with the bias.
        let n = oh * ow;
        let mut y = vec![0f32; n * self.out_ch];
        for ((o, plane), b) in planar.chunks_exact(n).enumerate().zip(&self.bias) {
            for (p, v) in plane.iter().enumerate() {
                y[p * self.out_ch + o] = v + b;
            }
        }
        (y, oh, ow)
    }
}
