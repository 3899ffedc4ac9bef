//! The image tower on the project's SIMD kernels, for inference (the training forward pass is candle's, in
//! [`super::HouseholdImageTower`]; a test holds the two equal).

use std::sync::Arc;

use candle_core::Tensor;
use candle_nn::Linear;

use super::{BackboneHeads, BackboneMaps, HouseholdImageTower, HouseholdVlConfig, ScratchParts};
use crate::kernels::{ConvKernel, Epilogue};
use crate::models::efficientnet_lite::EfficientNetLite;

/// The image tower on the project's SIMD convolution kernels, for inference: the same function as
/// [`HouseholdImageTower::forward`] (which training differentiates through candle's autograd; a test holds the
/// two equal), one frame at a time on planar buffers — no im2col of the whole batch, bias and ReLU fused.
#[derive(Debug, Clone)]
pub(crate) struct FastScratch {
    /// Per 3 × 3 convolution: kernel, bias, stride.
    pub(super) convs: Vec<(ConvKernel, Vec<f32>, usize)>,
    /// `[embed, channels]` row-major.
    patch_weight: Vec<f32>,
    patch_bias: Vec<f32>,
    /// `[embed, channels]` row-major.
    global_weight: Vec<f32>,
    global_bias: Vec<f32>,
    /// `[embed, channels]` row-major, with [`HouseholdVlConfig::global_context`].
    context_weight: Option<Vec<f32>>,
    /// [`HouseholdVlConfig::pooling_weights`], with centre-weighted pooling.
    centre_pooling: Option<Vec<f32>>,
}

impl FastScratch {
    fn new(tower: &HouseholdImageTower, parts: &ScratchParts) -> candle_core::Result<Self> {
        let flat = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
        let bias = |b: Option<&Tensor>, n: usize| match b {
            Some(b) => flat(b),
            None => Ok(vec![0f32; n]),
        };
        let mut convs = Vec::new();
        let mut in_ch = 3;
        for (i, (conv, (&out_ch, &stride))) in parts
            .convs
            .iter()
            .zip(tower.config.channels.iter().zip(&tower.config.strides))
            .enumerate()
        {
            let mut weight = flat(conv.weight())?;
            let mut b = bias(conv.bias(), out_ch)?;
            if let Some(norm) = parts.norms.get(i) {
                // Inference batch norm folded in: y = (conv(x) + b − mean) · γ / √(var + ε) + β.
                let (mean, var) = (flat(norm.running_mean())?, flat(norm.running_var())?);
                let (gamma, beta) = match norm.weight_and_bias() {
                    Some((g, be)) => (flat(g)?, flat(be)?),
                    None => (vec![1f32; out_ch], vec![0f32; out_ch]),
                };
                let per_out = weight.len() / out_ch;
                for o in 0..out_ch {
                    let scale = gamma[o] / (var[o] + norm.eps() as f32).sqrt();
                    weight[o * per_out..(o + 1) * per_out]
                        .iter_mut()
                        .for_each(|w| *w *= scale);
                    b[o] = (b[o] - mean[o]) * scale + beta[o];
                }
            }
            let kernel = ConvKernel::new(&weight, out_ch, in_ch, 3);
            convs.push((kernel, b, stride));
            in_ch = out_ch;
        }
        let e = tower.config.embed_dim;
        Ok(Self {
            convs,
            patch_weight: flat(parts.patch_proj.weight())?,
            patch_bias: bias(parts.patch_proj.bias(), e)?,
            global_weight: flat(parts.global_proj.weight())?,
            global_bias: bias(parts.global_proj.bias(), e)?,
            context_weight: parts
                .context_proj
                .as_ref()
                .map(|l| flat(l.weight()))
                .transpose()?,
            centre_pooling: tower
                .config
                .centre_pooling_sigma_patches
                .map(|_| tower.config.pooling_weights()),
        })
    }

    /// `(patches [grid², embed] row-major, global [embed])`, not normalised, of one planar RGB frame
    /// `[3, S, S]` in [0, 1] (S = `config.image_size`, the config the tower was built with); `threads` for the
    /// GEMMs.
    fn forward_frame(
        &self,
        config: &HouseholdVlConfig,
        rgb: &[f32],
        threads: usize,
    ) -> (Vec<f32>, Vec<f32>) {
        let size = config.image_size;
        let mut x: Vec<f32> = rgb.to_vec();
        for (c, chunk) in x.chunks_mut(size * size).enumerate() {
            let (m, inv) = (config.pixel_mean[c], 1.0 / config.pixel_std[c]);
            chunk.iter_mut().for_each(|v| *v = (*v - m) * inv);
        }
        let (mut h, mut w) = (size, size);
        for (kernel, bias, stride) in &self.convs {
            let (mut y, oh, ow) = kernel.forward(&x, h, w, *stride, 1, threads, Epilogue::IDENTITY);
            for (p, b) in y.chunks_mut(oh * ow).zip(bias) {
                p.iter_mut().for_each(|v| *v = (*v + b).max(0.0));
            }
            (x, h, w) = (y, oh, ow);
        }
        // The tower's constructor rejects empty channel lists.
        let c = config.channels.last().copied().unwrap_or(3);
        let (e, n) = (config.embed_dim, h * w);
        // Patch embeddings: [embed, channels] · [channels, patches], written transposed with the bias.
        let mut by_embed = vec![0f32; e * n];
        crate::kernels::sgemm(
            e,
            n,
            c,
            &self.patch_weight,
            c,
            &x,
            n,
            1,
            &mut by_embed,
            false,
            threads,
        );
        let pooled: Vec<f32> = match &self.centre_pooling {
            None => x
                .chunks(n)
                .map(|p| p.iter().sum::<f32>() / n as f32)
                .collect(),
            Some(weights) => x
                .chunks(n)
                .map(|p| p.iter().zip(weights).map(|(v, w)| v * w).sum::<f32>())
                .collect(),
        };
        let project = |weight: &[f32], k: usize| -> f32 {
            weight[k * c..(k + 1) * c]
                .iter()
                .zip(&pooled)
                .map(|(w, v)| w * v)
                .sum()
        };
        // Per embedding channel: the patch bias plus, with global context, the frame's context term.
        let offset: Vec<f32> = (0..e)
            .map(|k| {
                self.patch_bias[k]
                    + self
                        .context_weight
                        .as_deref()
                        .map_or(0.0, |w| project(w, k))
            })
            .collect();
        let mut patches = vec![0f32; n * e];
        for (k, row) in by_embed.chunks(n).enumerate() {
            for (p, v) in row.iter().enumerate() {
                patches[p * e + k] = v + offset[k];
            }
        }
        let global = (0..e)
            .map(|k| project(&self.global_weight, k) + self.global_bias[k])
            .collect();
        (patches, global)
    }
}

/// [`BackboneHeads`] on plain buffers: `(weight [in, out] row-major (in-major, for
/// [`crate::kernels::rows_matmul`]), bias)` per layer, the feature statistics.
#[derive(Debug, Clone)]
pub(crate) struct FastHeads {
    pub(super) dense: Vec<(Vec<f32>, Vec<f32>)>,
    pub(super) global: Vec<(Vec<f32>, Vec<f32>)>,
    pub(super) dense_norm: (Vec<f32>, Vec<f32>),
    pub(super) global_norm: (Vec<f32>, Vec<f32>),
}

impl FastHeads {
    fn new(heads: &BackboneHeads) -> candle_core::Result<Self> {
        let flat = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
        let layers = |ls: &[Linear]| -> candle_core::Result<Vec<(Vec<f32>, Vec<f32>)>> {
            ls.iter()
                .map(|l| {
                    let (out, inp) = l.weight().dims2()?;
                    Ok((
                        crate::kernels::in_major(&flat(l.weight())?, out, inp),
                        match l.bias() {
                            Some(b) => flat(b)?,
                            None => vec![0f32; out],
                        },
                    ))
                })
                .collect()
        };
        Ok(Self {
            dense: layers(&heads.dense)?,
            global: layers(&heads.global)?,
            dense_norm: (flat(&heads.dense_norm.0)?, flat(&heads.dense_norm.1)?),
            global_norm: (flat(&heads.global_norm.0)?, flat(&heads.global_norm.1)?),
        })
    }

    /// `(patches [grid², embed], global [embed])` of one frame. The dense head's first layer is split: the
    /// tap part per patch, the head-convolution part once per stride-32 cell (each repeats over 2 × 2 patches
    /// in the features), so the 1280-wide half costs a quarter of a per-patch product.
    fn forward_frame(
        &self,
        net: &EfficientNetLite,
        config: &HouseholdVlConfig,
        rgb: &[f32],
        threads: usize,
        keep_block: Option<usize>,
    ) -> (Vec<f32>, Vec<f32>, BackboneTaps) {
        let maps = BackboneMaps::of(net, config, rgb, threads, keep_block);
        let (tc, hc) = (maps.tap_channels, maps.head_channels);
        let f = tc + hc;
        let (mean, inv) = &self.dense_norm;
        let standardise = |rows: &[f32], width: usize, offset: usize| -> Vec<f32> {
            rows.chunks_exact(width)
                .flat_map(|row| {
                    row.iter()
                        .enumerate()
                        .map(move |(i, v)| (v - mean[offset + i]) * inv[offset + i])
                })
                .collect()
        };
        let (tap_std, head_std) = (
            standardise(&maps.tap, tc, 0),
            standardise(&maps.head, hc, tc),
        );
        let (w0, b0) = &self.dense[0];
        let out = b0.len();
        let (n, cells) = (maps.patches(), maps.head_h * maps.head_w);
        let mut by_patch = vec![0f32; n * out];
        let mut by_cell = vec![0f32; cells * out];
        // The two halves of the first layer side by side (each a single-threaded GEMM).
        // (In-major weights: the tap half is their first `tc` rows, the head half the rest.)
        let mut tap_half =
            || crate::kernels::rows_matmul(&tap_std, tc, &w0[..tc * out], out, &mut by_patch, 1);
        let mut head_half =
            || crate::kernels::rows_matmul(&head_std, hc, &w0[tc * out..], out, &mut by_cell, 1);
        if threads > 1 {
            rayon::join(tap_half, head_half);
        } else {
            tap_half();
            head_half();
        }
        // Global input: the mean of the per-patch features (each patch's tap row and its cell's head row).
        let mut pooled = vec![0f32; f];
        for (p, row) in by_patch.chunks_exact_mut(out).enumerate() {
            let q = maps.cell_of(p);
            let cell = &by_cell[q * out..(q + 1) * out];
            for ((v, c), b) in row.iter_mut().zip(cell).zip(b0) {
                *v += c + b;
            }
            pooled[..tc]
                .iter_mut()
                .zip(maps.tap_row(p))
                .for_each(|(a, v)| *a += v / n as f32);
            pooled[tc..]
                .iter_mut()
                .zip(maps.head_row(q))
                .for_each(|(a, v)| *a += v / n as f32);
        }
        let patches = Self::layers_from(&self.dense[1..], by_patch, out, true, threads);
        let global = Self::run(&self.global, &self.global_norm, &pooled, f, 1);
        // The maps are read; their buffers move on to whoever else reads the backbone.
        let taps = BackboneTaps {
            kept: maps.kept,
            head: (maps.head, maps.head_h, maps.head_w),
        };
        (patches, global, taps)
    }

    /// The remaining layers (ReLU before each) on `[n, width]` activations.
    fn layers_from(
        layers: &[(Vec<f32>, Vec<f32>)],
        mut cur: Vec<f32>,
        mut width: usize,
        relu_first: bool,
        threads: usize,
    ) -> Vec<f32> {
        let n = cur.len() / width.max(1);
        for (i, (w, b)) in layers.iter().enumerate() {
            if i > 0 || relu_first {
                cur.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            let out = b.len();
            let mut y = crate::kernels::bias_rows(b, n);
            crate::kernels::rows_matmul(&cur, width, w, out, &mut y, threads);
            (cur, width) = (y, out);
        }
        cur
    }

    /// `[n, out]` of rows `[n, in]`: standardise, then the layers (ReLU between).
    fn run(
        layers: &[(Vec<f32>, Vec<f32>)],
        norm: &(Vec<f32>, Vec<f32>),
        x: &[f32],
        features: usize,
        threads: usize,
    ) -> Vec<f32> {
        let cur: Vec<f32> = x
            .chunks_exact(features)
            .flat_map(|row| {
                row.iter()
                    .zip(&norm.0)
                    .zip(&norm.1)
                    .map(|((v, m), s)| (v - m) * s)
            })
            .collect();
        Self::layers_from(layers, cur, features, false, threads)
    }
}

/// Backbone maps of one frame beside the tower's output, for what else reads the backbone (the ImageNet
/// bridge, `crate::vl::imagenet`): interleaved `([h, w, c], h, w)`.
#[derive(Debug, Clone)]
pub(crate) struct BackboneTaps {
    /// The output of the block asked for, if one was.
    pub(crate) kept: Option<(Vec<f32>, usize, usize)>,
    /// The head convolution's output (the tower's own backbone: fine-tuned where the tower was).
    pub(crate) head: (Vec<f32>, usize, usize),
}

/// The inference path of either tower.
#[derive(Debug, Clone)]
pub(crate) enum FastTower {
    Scratch(FastScratch),
    Backbone {
        heads: FastHeads,
        net: Arc<EfficientNetLite>,
    },
}

impl FastTower {
    pub(crate) fn new(tower: &HouseholdImageTower) -> candle_core::Result<Self> {
        match (&tower.scratch, &tower.heads, &tower.backbone) {
            (Some(parts), _, _) => Ok(Self::Scratch(FastScratch::new(tower, parts)?)),
            (None, Some(heads), Some(net)) => Ok(Self::Backbone {
                heads: FastHeads::new(heads)?,
                net: net.clone(),
            }),
            _ => candle_core::bail!("backbone tower without its backbone"),
        }
    }

    /// `(patches [grid², embed] row-major, global [embed])`, not normalised, of one planar RGB frame
    /// `[3, S, S]` in [0, 1] (`threads` for the GEMMs), and for a backbone tower its backbone maps (with
    /// `keep_block`'s output); `None` for the from-scratch CNN.
    pub(crate) fn forward_frame_with_taps(
        &self,
        config: &HouseholdVlConfig,
        rgb: &[f32],
        threads: usize,
        keep_block: Option<usize>,
    ) -> (Vec<f32>, Vec<f32>, Option<BackboneTaps>) {
        match self {
            Self::Scratch(t) => {
                let (patches, global) = t.forward_frame(config, rgb, threads);
                (patches, global, None)
            }
            Self::Backbone { heads, net } => {
                let (patches, global, taps) =
                    heads.forward_frame(net, config, rgb, threads, keep_block);
                (patches, global, Some(taps))
            }
        }
    }
}
