//! The RNR-Map encoder: RGB-D frame → grid of 32-d pixel latents at half resolution.
//!
//! `conv_in (3×3, 4→64) → ConvResBlock2d(64→128, downsample) → conv_out (1×1, 128→32)`, StyleGAN2 layers
//! with equalized learning rate (RNR-Map `gsn/common/encoder.py`):
//! ```text
//! h    = lrelu(conv3x3(x) + b)                                   conv_in
//! main = lrelu(conv3x3_s2(blur_p2(lrelu(conv3x3(h) + b1))) + b2)  ConvResBlock2d.conv1, conv2
//! skip = conv1x1_s2(blur_p1(h))                                   ConvResBlock2d.skip
//! out  = conv1x1((main + skip) / √2) + b                          conv_out
//! ```
//! with `lrelu(x) = leaky_relu(x, 0.2)·√2` and `blur` the `[1,3,3,1]⊗[1,3,3,1]/64` FIR. The convolutions run as
//! SIMD GEMMs on planar buffers ([`crate::kernels`]: conv1 by Winograd F(4×4, 3×3), conv2 as shifted GEMMs
//! over the polyphase components); each activation is applied as its convolution writes its output, and the
//! skip GEMM adds straight into the main path. Frames of a batch run in parallel.
//! [`RnrEncoder::forward`] returns the raw output; [`RnrEncoder::encode`] L2-normalises every pixel latent over
//! channels as `embed_obs` does.

use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use super::RnrConfig;
use crate::core::profile::stage;
use crate::kernels::{
    blur_separable, buffers, normalize_pixels, scale_in_place, separable_factor, ConvKernel,
    Epilogue, WinogradKernel,
};

/// Extra output rows computed on each inner side of a band of [`RnrEncoder::forward_frame_pieces`]: zero
/// padding at a cut makes exactly the band's 3 outermost output rows differ from the whole frame's. conv_in
/// spoils 1 input row at the cut and conv1 2 more; conv1's F(4×4, 3×3) Winograd tiles mix all 6 rows of a
/// patch into each of their 4 output rows (exactly in exact arithmetic, not in rounding), so the whole tile at
/// the cut differs; the 4-tap blur and the stride-2 conv2 leave 3 output rows spoiled. The halo is 4, the next
/// even number, so that bands start on a multiple of 4 input rows and the tiles line up with the whole
/// frame's; the unit test fails with 2.
const PIECE_HALO_ROWS: usize = 4;
/// Bands thinner than this many output rows cost more in halo than the hand-offs they save.
const PIECE_MIN_OUTPUT_ROWS: usize = 16;

/// An equalized-LR conv: weights `[out, in, k, k]` scaled by `1/sqrt(in·k²)`, plus its (activation) bias.
#[derive(Debug, Clone)]
struct EqConv {
    kernel: ConvKernel,
    bias: Option<Vec<f32>>,
}

impl EqConv {
    fn load(
        vb_weight: VarBuilder,
        vb_bias: Option<(VarBuilder, &str)>,
        in_ch: usize,
        out_ch: usize,
        k: usize,
    ) -> candle_core::Result<Self> {
        let scale = 1.0 / ((in_ch * k * k) as f64).sqrt();
        let w = (vb_weight.get((out_ch, in_ch, k, k), "weight")? * scale)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let bias = match vb_bias {
            Some((vb, name)) => Some(vb.get(out_ch, name)?.to_vec1::<f32>()?),
            None => None,
        };
        Ok(EqConv {
            kernel: ConvKernel::new(&w, out_ch, in_ch, k),
            bias,
        })
    }
}

impl EqConv {
    /// The StyleGAN2 activation `leaky_relu(x + bias, 0.2)·√2` of this conv's output.
    fn activation(&self) -> Epilogue<'_> {
        Epilogue::bias_leaky_relu(self.bias.as_deref().unwrap_or_default())
    }
}

fn load_blur(vb: VarBuilder) -> candle_core::Result<Vec<f32>> {
    let k = vb.get((4, 4), "kernel")?.flatten_all()?.to_vec1::<f32>()?;
    separable_factor(&k, 4).ok_or_else(|| {
        candle_core::Error::Msg(format!("{}: blur kernel is not separable", vb.prefix()))
    })
}

/// The RNR-Map encoder (`encoder.*` in the checkpoints).
#[derive(Debug, Clone)]
pub struct RnrEncoder {
    conv_in: EqConv,
    conv1: EqConv,
    /// `conv1` (3 × 3, 64 → 64, the encoder's heaviest layer) by Winograd: F(4×4, 3×3) on sizes that are
    /// multiples of 4, else F(2×2, 3×3).
    conv1_winograd: WinogradKernel,
    conv2_blur: Vec<f32>,
    conv2: EqConv,
    skip_blur: Vec<f32>,
    skip: EqConv,
    conv_out: EqConv,
    in_channels: usize,
    out_channels: usize,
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
        let scaled =
            |vb: VarBuilder, out_ch: usize, in_ch: usize| -> candle_core::Result<Vec<f32>> {
                (vb.get((out_ch, in_ch, 3, 3), "weight")? * (1.0 / ((in_ch * 9) as f64).sqrt()))?
                    .flatten_all()?
                    .to_vec1::<f32>()
            };
        Ok(RnrEncoder {
            conv1_winograd: WinogradKernel::new(
                &scaled(block.pp("conv1.0"), c_mid, c_mid)?,
                c_mid,
                c_mid,
            ),
            conv_in: EqConv::load(
                vb.pp("conv_in.0"),
                Some((vb.pp("conv_in.1"), "bias")),
                c_in,
                c_mid,
                3,
            )?,
            conv1: EqConv::load(
                block.pp("conv1.0"),
                Some((block.pp("conv1.1"), "bias")),
                c_mid,
                c_mid,
                3,
            )?,
            conv2_blur: load_blur(block.pp("conv2.0"))?,
            conv2: EqConv::load(
                block.pp("conv2.1"),
                Some((block.pp("conv2.2"), "bias")),
                c_mid,
                c_max,
                3,
            )?,
            skip_blur: load_blur(block.pp("skip.0"))?,
            skip: EqConv::load(block.pp("skip.1"), None, c_mid, c_max, 1)?,
            conv_out: EqConv::load(
                vb.pp("conv_out.0"),
                Some((vb.pp("conv_out.0"), "bias")),
                c_max,
                c_out,
                1,
            )?,
            in_channels: c_in,
            out_channels: c_out,
            in_res: cfg.img_res,
        })
    }

    /// Input resolution (pixels per side) the encoder was trained at.
    pub fn input_resolution(&self) -> usize {
        self.in_res
    }

    /// Raw output `[32, H/2, W/2]` of one planar frame `[4, H, W]`; `threads` for the GEMMs.
    pub(crate) fn forward_frame(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        threads: usize,
    ) -> (Vec<f32>, usize, usize) {
        let (h0, hh, hw) = stage("encoder: conv_in 3x3 4->64", || {
            self.conv_in
                .kernel
                .forward(x, h, w, 1, 1, threads, self.conv_in.activation())
        });
        let c_mid = self.conv1.kernel.in_ch;
        // main path
        let a = stage("encoder: conv1 3x3 64->64 (Winograd)", || {
            if hh % 2 == 0 && hw % 2 == 0 {
                self.conv1_winograd
                    .forward(&h0, hh, hw, threads, self.conv1.activation())
            } else {
                let (y, _, _) =
                    self.conv1
                        .kernel
                        .forward(&h0, hh, hw, 1, 1, threads, self.conv1.activation());
                y
            }
        });
        let (ab, bh, bw) = stage("encoder: blurs", || {
            blur_separable(&a, c_mid, hh, hw, &self.conv2_blur, 2, 1)
        });
        buffers::recycle(a);
        let (mut main, oh, ow) = stage("encoder: conv2 3x3/2 64->128", || {
            self.conv2
                .kernel
                .forward(&ab, bh, bw, 2, 0, threads, self.conv2.activation())
        });
        buffers::recycle(ab);
        // skip path: blur then every other pixel, then 1×1, added to the main path by its GEMM
        let (sb, sh, sw) = stage("encoder: blurs", || {
            blur_separable(&h0, c_mid, hh, hw, &self.skip_blur, 1, 2)
        });
        debug_assert_eq!((sh, sw), (oh, ow));
        stage("encoder: skip + conv_out 1x1", || {
            self.skip
                .kernel
                .pointwise_into(&sb, oh * ow, &mut main, true, threads);
            scale_in_place(&mut main, std::f32::consts::FRAC_1_SQRT_2);
        });
        buffers::recycle(sb);
        buffers::recycle(h0);
        let conv_out_bias = match &self.conv_out.bias {
            Some(b) => Epilogue::bias_only(b),
            None => Epilogue::IDENTITY,
        };
        let (out, _, _) = stage("encoder: skip + conv_out 1x1", || {
            self.conv_out
                .kernel
                .forward(&main, oh, ow, 1, 0, threads, conv_out_bias)
        });
        buffers::recycle(main);
        (out, oh, ow)
    }

    /// One frame cut into `pieces` bands of rows, each run on its own thread from input to output (one
    /// hand-off per frame instead of one per layer, and the element-wise passes in parallel too). Each band is
    /// computed with [`PIECE_HALO_ROWS`] extra output rows on each inner side, which hold the wrong values
    /// that zero padding at a cut leaves in the band's edges, and starts on a multiple of 4 input rows so the
    /// Winograd tiles and the stride-2 phases line up with the whole frame's: the output is identical to
    /// [`Self::forward_frame`]'s, bit for bit. Falls back to the layer-parallel frame when the bands would
    /// be too thin to pay for their halos.
    pub(crate) fn forward_frame_pieces(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        pieces: usize,
    ) -> (Vec<f32>, usize, usize) {
        let (oh, ow) = (h / 2, w / 2);
        let threads = pieces;
        let pieces = pieces.min(oh / PIECE_MIN_OUTPUT_ROWS);
        if pieces < 2 || !h.is_multiple_of(8) || !w.is_multiple_of(2) {
            return self.forward_frame(x, h, w, threads.max(1));
        }
        let c_in = self.in_channels;
        // Output rows [lo, hi) of band p, on multiples of 4.
        let bounds: Vec<(usize, usize)> = (0..pieces)
            .map(|p| {
                let cut = |q: usize| (oh * q / pieces) / 4 * 4;
                (cut(p), if p + 1 == pieces { oh } else { cut(p + 1) })
            })
            .collect();
        let bands: Vec<(Vec<f32>, usize, usize)> = bounds
            .par_iter()
            .map(|&(lo, hi)| {
                let (elo, ehi) = (
                    lo.saturating_sub(PIECE_HALO_ROWS),
                    (hi + PIECE_HALO_ROWS).min(oh),
                );
                let rows = 2 * (ehi - elo);
                let mut band = buffers::take(c_in * rows * w);
                for c in 0..c_in {
                    let src = &x[(c * h + 2 * elo) * w..(c * h + 2 * elo + rows) * w];
                    band[c * rows * w..(c + 1) * rows * w].copy_from_slice(src);
                }
                let (out, bh, bw) = self.forward_frame(&band, rows, w, 1);
                buffers::recycle(band);
                debug_assert_eq!((bh, bw), (ehi - elo, ow));
                (out, lo - elo, hi - lo)
            })
            .collect();
        let c_out = self.out_channels;
        let mut out = buffers::take(c_out * oh * ow);
        for ((band, skip, keep), &(lo, _)) in bands.into_iter().zip(&bounds) {
            let bh = band.len() / (c_out * ow);
            for c in 0..c_out {
                let src = &band[(c * bh + skip) * ow..(c * bh + skip + keep) * ow];
                out[(c * oh + lo) * ow..(c * oh + lo + keep) * ow].copy_from_slice(src);
            }
            buffers::recycle(band);
        }
        (out, oh, ow)
    }

    /// Raw outputs of `b` planar frames `[b, 4, h, w]` (flattened): frames run in parallel, or one frame in
    /// bands of rows ([`Self::forward_frame_pieces`]). Returns `([b, 32, h/2, w/2], h/2, w/2)`.
    pub(crate) fn forward_planar(
        &self,
        data: &[f32],
        b: usize,
        h: usize,
        w: usize,
    ) -> (Vec<f32>, usize, usize) {
        let per = self.in_channels * h * w;
        assert_eq!(data.len(), b * per, "encoder input size");
        let mut outputs: Vec<(Vec<f32>, usize, usize)> = if b == 1 {
            vec![self.forward_frame_pieces(data, h, w, rayon::current_num_threads())]
        } else {
            data.par_chunks(per)
                .map(|f| self.forward_frame(f, h, w, 1))
                .collect()
        };
        let (oh, ow) = (outputs[0].1, outputs[0].2);
        if outputs.len() == 1 {
            let (out, _, _) = outputs.pop().expect("one output");
            return (out, oh, ow);
        }
        let mut all = Vec::with_capacity(outputs.iter().map(|o| o.0.len()).sum());
        for (out, _, _) in outputs {
            all.extend_from_slice(&out);
            buffers::recycle(out);
        }
        (all, oh, ow)
    }

    /// Unit-norm pixel latents of `b` planar frames (`F.normalize` over channels, eps 1e-12), laid out
    /// `[b, 32, h/2, w/2]`.
    pub(crate) fn encode_planar(
        &self,
        data: &[f32],
        b: usize,
        h: usize,
        w: usize,
    ) -> (Vec<f32>, usize, usize) {
        let (mut out, oh, ow) = self.forward_planar(data, b, h, w);
        let (c, n) = (self.out_channels, oh * ow);
        out.par_chunks_mut(c * n)
            .for_each(|frame| normalize_pixels(frame, n));
        (out, oh, ow)
    }

    fn check_input(&self, x: &Tensor) -> candle_core::Result<(usize, usize, usize, Vec<f32>)> {
        let (b, c, h, w) = x.dims4()?;
        if c != self.in_channels {
            candle_core::bail!(
                "encoder expects {} input channels, got {c}",
                self.in_channels
            );
        }
        let data = x
            .to_dtype(candle_core::DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        Ok((b, h, w, data))
    }

    /// Raw encoder output `[B, 32, H/2, W/2]` of `[B, 4, H, W]` input (`R, G, B` in [0, 1], depth / 10 m).
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, h, w, data) = self.check_input(x)?;
        let (out, oh, ow) = self.forward_planar(&data, b, h, w);
        Tensor::from_vec(out, (b, self.out_channels, oh, ow), &Device::Cpu)
    }

    /// Unit-norm pixel latents `[B, 32, H/2, W/2]` (see `RnrEncoder::encode_planar`).
    pub fn encode(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, h, w, data) = self.check_input(x)?;
        let (out, oh, ow) = self.encode_planar(&data, b, h, w);
        Tensor::from_vec(out, (b, self.out_channels, oh, ow), &Device::Cpu)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use candle_core::{Device, Tensor};

    use super::RnrEncoder;
    use crate::models::rnr::{RnrConfig, RnrVariant};

    /// The large encoder with deterministic pseudo-random weights (the published layer names and shapes).
    pub(super) fn encoder() -> RnrEncoder {
        let mut seed = 12345u64;
        let mut next = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        };
        let mut t = |shape: &[usize]| {
            let n: usize = shape.iter().product();
            Tensor::from_vec(
                (0..n).map(|_| next()).collect::<Vec<f32>>(),
                shape,
                &Device::Cpu,
            )
            .unwrap()
        };
        let f = [1f32, 3., 3., 1.];
        let blur: Vec<f32> = (0..16).map(|i| f[i / 4] * f[i % 4] / 64.0).collect();
        let blur = Tensor::from_vec(blur, (4, 4), &Device::Cpu).unwrap();
        let mut m = HashMap::new();
        for (name, shape) in [
            ("conv_in.0.weight", vec![64, 4, 3, 3]),
            ("conv_in.1.bias", vec![64]),
            ("layers.0.conv1.0.weight", vec![64, 64, 3, 3]),
            ("layers.0.conv1.1.bias", vec![64]),
            ("layers.0.conv2.1.weight", vec![128, 64, 3, 3]),
            ("layers.0.conv2.2.bias", vec![128]),
            ("layers.0.skip.1.weight", vec![128, 64, 1, 1]),
            ("conv_out.0.weight", vec![32, 128, 1, 1]),
            ("conv_out.0.bias", vec![32]),
        ] {
            m.insert(name.to_string(), t(&shape));
        }
        m.insert("layers.0.conv2.0.kernel".into(), blur.clone());
        m.insert("layers.0.skip.0.kernel".into(), blur);
        let vb = candle_nn::VarBuilder::from_tensors(m, candle_core::DType::F32, &Device::Cpu);
        RnrEncoder::new(vb, &RnrConfig::for_variant(RnrVariant::Large)).unwrap()
    }

    #[test]
    fn bands_of_rows_give_the_whole_frames_numbers_bit_for_bit() {
        let enc = encoder();
        for (h, w) in [(128usize, 128usize), (96, 40), (200, 64)] {
            let x: Vec<f32> = (0..4 * h * w)
                .map(|i| (i * 7919 % 1013) as f32 / 1013.0)
                .collect();
            let (whole, oh, ow) = enc.forward_frame(&x, h, w, 1);
            for pieces in [2usize, 3, 5] {
                let (banded, bh, bw) = enc.forward_frame_pieces(&x, h, w, pieces);
                assert_eq!((bh, bw), (oh, ow));
                let first_diff = whole
                    .iter()
                    .zip(&banded)
                    .position(|(a, b)| a.to_bits() != b.to_bits());
                assert_eq!(first_diff, None, "{h}x{w} in {pieces} bands");
            }
        }
    }
}

#[cfg(test)]
mod timing {
    /// Per-layer thread time of one 128² frame on one thread (`cargo test --release --lib encoder_layer_times
    /// -- --ignored --nocapture`); for tuning the kernels, not a check.
    #[test]
    #[ignore]
    fn encoder_layer_times() {
        let enc = super::tests::encoder();
        let (h, w) = (128usize, 128usize);
        let x: Vec<f32> = (0..4 * h * w)
            .map(|i| (i * 7919 % 1013) as f32 / 1013.0)
            .collect();
        for _ in 0..5 {
            let _ = enc.forward_frame(&x, h, w, 1);
        }
        let frames = 100;
        let (_, profile) = crate::core::profile::record(|| {
            for _ in 0..frames {
                let (o, _, _) = enc.forward_frame(&x, h, w, 1);
                crate::kernels::buffers::recycle(o);
            }
        });
        println!("{}", profile.table(Some((frames, "frame"))));
    }
}
