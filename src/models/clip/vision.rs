//! The image tower's transformer blocks on flat f32 rows: one pass of whole-batch GEMMs per projection (query, key
//! and value as one `[width, 3·width]` product), attention per image and head read in place from that product
//! (no head split or transpose copies), the biases and activation in one pass after each GEMM, and the residual
//! sums accumulated by the GEMMs themselves. The text tower keeps the candle blocks of [`super::EncoderLayer`].
//!
//! The numbers are the candle blocks' to rounding: the attention scale multiplies `q·k` instead of `q`, and sums
//! run in SIMD lanes (the parity tests hold both to OpenAI's CLIP at 1e-4).

use candle_nn::VarBuilder;
use rayon::prelude::*;

use super::{ClipConfig, ClipTowerConfig};
use crate::kernels::buffers;
use crate::kernels::linear::{activate, Activation};

/// One pre-norm ViT block, weights in-major (`[in, out]` row-major, as the GEMM reads them).
#[derive(Debug, Clone)]
pub(super) struct VisionBlock {
    ln1: (Vec<f32>, Vec<f32>),
    /// `[width, 3·width]`: query, key and value columns side by side.
    qkv_weight: Vec<f32>,
    qkv_bias: Vec<f32>,
    out_weight: Vec<f32>,
    out_bias: Vec<f32>,
    ln2: (Vec<f32>, Vec<f32>),
    fc1_weight: Vec<f32>,
    fc1_bias: Vec<f32>,
    fc2_weight: Vec<f32>,
    fc2_bias: Vec<f32>,
    width: usize,
    hidden: usize,
    heads: usize,
    eps: f32,
    act: Activation,
}

fn vec1(vb: &VarBuilder, len: usize, name: &str) -> candle_core::Result<Vec<f32>> {
    vb.get(len, name)?.to_vec1::<f32>()
}

/// `[out, in]` weights of `vb` as in-major `[in, out]`.
fn in_major(vb: &VarBuilder, out: usize, inp: usize) -> candle_core::Result<candle_core::Tensor> {
    vb.get((out, inp), "weight")?.t()?.contiguous()
}

impl VisionBlock {
    /// Loads block `encoder.layers.i` from `vb` (Hugging Face `CLIPEncoderLayer` names).
    pub(super) fn new(
        vb: VarBuilder,
        c: &ClipTowerConfig,
        cfg: &ClipConfig,
    ) -> candle_core::Result<Self> {
        let (h, i) = (c.hidden_size, c.intermediate_size);
        let att = vb.pp("self_attn");
        let flat = |t: candle_core::Tensor| t.flatten_all()?.to_vec1::<f32>();
        let qkv = candle_core::Tensor::cat(
            &[
                &in_major(&att.pp("q_proj"), h, h)?,
                &in_major(&att.pp("k_proj"), h, h)?,
                &in_major(&att.pp("v_proj"), h, h)?,
            ],
            1,
        )?;
        let mut qkv_bias = vec1(&att.pp("q_proj"), h, "bias")?;
        qkv_bias.extend(vec1(&att.pp("k_proj"), h, "bias")?);
        qkv_bias.extend(vec1(&att.pp("v_proj"), h, "bias")?);
        let ln = |name: &str| -> candle_core::Result<(Vec<f32>, Vec<f32>)> {
            Ok((
                vec1(&vb.pp(name), h, "weight")?,
                vec1(&vb.pp(name), h, "bias")?,
            ))
        };
        Ok(VisionBlock {
            ln1: ln("layer_norm1")?,
            qkv_weight: flat(qkv)?,
            qkv_bias,
            out_weight: flat(in_major(&att.pp("out_proj"), h, h)?)?,
            out_bias: vec1(&att.pp("out_proj"), h, "bias")?,
            ln2: ln("layer_norm2")?,
            fc1_weight: flat(in_major(&vb.pp("mlp.fc1"), i, h)?)?,
            fc1_bias: vec1(&vb.pp("mlp.fc1"), i, "bias")?,
            fc2_weight: flat(in_major(&vb.pp("mlp.fc2"), h, i)?)?,
            fc2_bias: vec1(&vb.pp("mlp.fc2"), h, "bias")?,
            width: h,
            hidden: i,
            heads: c.num_attention_heads,
            eps: cfg.layer_norm_eps as f32,
            act: cfg.activation,
        })
    }
}

/// Work buffers of one forward pass (from [`buffers`], handed back at the end).
struct Scratch {
    normed: Vec<f32>,
    qkv: Vec<f32>,
    heads: Vec<f32>,
    attended: Vec<f32>,
    hidden: Vec<f32>,
}

/// `y[rows × n] = act(y + bias)` per row, rows in parallel.
fn bias_act(y: &mut [f32], bias: &[f32], act: Option<Activation>) {
    let n = bias.len();
    let rows_per_task = (32_768 / n).max(1);
    y.par_chunks_mut(rows_per_task * n)
        .for_each(|rows| bias_act_rows(rows, bias, act));
}

crate::kernels::multiversion! {
    /// [`bias_act`] on whole rows, vectorised ([`activate`]'s exponential is [`crate::kernels::exp_f32`]).
    fn bias_act_rows(rows: &mut [f32], bias: &[f32], act: Option<Activation>) {
        for row in rows.chunks_exact_mut(bias.len()) {
            match act {
                None => add_rows(row, bias),
                Some(a) => row
                    .iter_mut()
                    .zip(bias)
                    .for_each(|(v, b)| *v = activate(*v + b, Some(a))),
            }
        }
    }
}

/// `c (+)= a · B` over the pool's threads, `B` with row stride `b_rs` and contiguous columns.
#[allow(clippy::too_many_arguments)]
fn gemm(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], b_rs: usize, c: &mut [f32], acc: bool) {
    let threads = rayon::current_num_threads();
    crate::kernels::sgemm_rows(m, n, k, a, b, b_rs, 1, c, acc, threads)
}

/// Self-attention of every image and head: `softmax(q kᵀ / √d) v` from the `[rows, 3·width]` query-key-value
/// rows, into `heads` as `[batch, heads, tokens, d]` blocks, then gathered into `attended` `[rows, width]`.
fn attention(
    qkv: &[f32],
    batch: usize,
    tokens: usize,
    width: usize,
    heads: usize,
    per_head: &mut [f32],
    attended: &mut [f32],
) {
    let d = width / heads;
    let stride = 3 * width;
    let scale = 1.0 / (d as f32).sqrt();
    per_head[..batch * tokens * width]
        .par_chunks_mut(tokens * d)
        .enumerate()
        .for_each_init(
            || vec![0f32; tokens * tokens],
            |scores, (task, out)| {
                let (b, head) = (task / heads, task % heads);
                let base = b * tokens * stride + head * d;
                // scores = q · kᵀ: k's rows read as columns (row stride 1, column stride 3·width).
                crate::kernels::sgemm(
                    tokens,
                    tokens,
                    d,
                    &qkv[base..],
                    stride,
                    &qkv[base + width..],
                    1,
                    stride,
                    scores,
                    false,
                    1,
                );
                for row in scores.chunks_exact_mut(tokens) {
                    crate::kernels::softmax_scaled(row, scale);
                }
                crate::kernels::sgemm(
                    tokens,
                    d,
                    tokens,
                    scores,
                    tokens,
                    &qkv[base + 2 * width..],
                    stride,
                    1,
                    out,
                    false,
                    1,
                );
            },
        );
    attended[..batch * tokens * width]
        .par_chunks_mut(tokens * width)
        .enumerate()
        .for_each(|(b, rows)| {
            for (t, row) in rows.chunks_exact_mut(width).enumerate() {
                for head in 0..heads {
                    let src = ((b * heads + head) * tokens + t) * d;
                    row[head * d..(head + 1) * d].copy_from_slice(&per_head[src..src + d]);
                }
            }
        });
}

/// Adds `bias` to every `bias.len()`-wide row of `x` (the start of a residual GEMM; inlined, so that inside
/// [`bias_act_rows`] it is compiled for that function's SIMD level).
#[inline(always)]
fn add_rows(x: &mut [f32], bias: &[f32]) {
    for row in x.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
    }
}

/// Runs `blocks` on the token rows `x` (`[batch · tokens, width]`, in place). With `value_path_last`, the last
/// block is MaskCLIP's: its value path replaces attention (`x + out_proj(v_proj(ln_1(x)))`), MLP kept.
pub(super) fn run_blocks(
    blocks: &[VisionBlock],
    x: &mut [f32],
    batch: usize,
    tokens: usize,
    value_path_last: bool,
) {
    let Some(first) = blocks.first() else {
        return;
    };
    let (w, hid) = (first.width, first.hidden);
    let rows = batch * tokens;
    assert_eq!(x.len(), rows * w, "vision blocks: token rows do not match");
    let mut s = Scratch {
        normed: buffers::take(rows * w),
        qkv: buffers::take(rows * 3 * w),
        heads: buffers::take(rows * w),
        attended: buffers::take(rows * w),
        hidden: buffers::take(rows * hid),
    };
    for (bi, blk) in blocks.iter().enumerate() {
        let _stage = crate::core::profile::StageGuard::new("CLIP image block");
        crate::kernels::layer_norm_rows(x, w, &blk.ln1.0, &blk.ln1.1, blk.eps, &mut s.normed);
        if value_path_last && bi + 1 == blocks.len() {
            // v = v_proj(ln_1(x)): the value columns of the stacked weights.
            gemm(
                rows,
                w,
                w,
                &s.normed,
                &blk.qkv_weight[2 * w..],
                3 * w,
                &mut s.attended,
                false,
            );
            bias_act(&mut s.attended, &blk.qkv_bias[2 * w..], None);
        } else {
            gemm(
                rows,
                3 * w,
                w,
                &s.normed,
                &blk.qkv_weight,
                3 * w,
                &mut s.qkv,
                false,
            );
            bias_act(&mut s.qkv, &blk.qkv_bias, None);
            attention(
                &s.qkv,
                batch,
                tokens,
                w,
                blk.heads,
                &mut s.heads,
                &mut s.attended,
            );
        }
        // x += out_proj(attended)
        add_rows(x, &blk.out_bias);
        gemm(rows, w, w, &s.attended, &blk.out_weight, w, x, true);
        // x += fc2(act(fc1(ln_2(x))))
        crate::kernels::layer_norm_rows(x, w, &blk.ln2.0, &blk.ln2.1, blk.eps, &mut s.normed);
        gemm(
            rows,
            hid,
            w,
            &s.normed,
            &blk.fc1_weight,
            hid,
            &mut s.hidden,
            false,
        );
        bias_act(&mut s.hidden, &blk.fc1_bias, Some(blk.act));
        add_rows(x, &blk.fc2_bias);
        gemm(rows, w, hid, &s.hidden, &blk.fc2_weight, w, x, true);
    }
    for b in [s.normed, s.qkv, s.heads, s.attended, s.hidden] {
        buffers::recycle(b);
    }
}
