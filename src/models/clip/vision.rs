//! The image tower's transformer blocks on flat f32 rows: one pass of whole-batch GEMMs per projection (query, key
//! and value as one `[width, 3·width]` product), attention per image and head read in place from that product
//! (no head split or transpose copies), the biases and activation in one pass after each GEMM, and the residual
//! sums accumulated by the GEMMs themselves; for an image embedding the last block computes keys and values for
//! every token and the rest for the class tokens alone ([`LastBlock::ClassToken`]). The text tower keeps the candle
//! blocks of [`super::EncoderLayer`].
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
                let keys_values = (&qkv[base + width..], &qkv[base + 2 * width..], stride);
                head_attention(
                    &qkv[base..],
                    stride,
                    tokens,
                    keys_values,
                    d,
                    scale,
                    scores,
                    out,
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

/// One head's `softmax(q kᵀ · scale) v` for `queries` rows of `q` (row stride `q_rs`, `d` wide) over the tokens
/// of `keys_values` (keys, values, their common row stride; `scores.len() / queries` tokens), into `out`
/// (`[queries, d]`). `scores` is `[queries, tokens]` scratch.
#[allow(clippy::too_many_arguments)]
fn head_attention(
    q: &[f32],
    q_rs: usize,
    queries: usize,
    (keys, values, kv_rs): (&[f32], &[f32], usize),
    d: usize,
    scale: f32,
    scores: &mut [f32],
    out: &mut [f32],
) {
    let tokens = scores.len() / queries;
    // scores = q · kᵀ: k's rows read as columns (row stride 1, column stride kv_rs).
    crate::kernels::sgemm(
        queries, tokens, d, q, q_rs, keys, 1, kv_rs, scores, false, 1,
    );
    for row in scores.chunks_exact_mut(tokens) {
        crate::kernels::softmax_scaled(row, scale);
    }
    crate::kernels::sgemm(
        queries, d, tokens, scores, tokens, values, kv_rs, 1, out, false, 1,
    );
}

/// Adds `bias` to every `bias.len()`-wide row of `x` (the start of a residual GEMM; inlined, so that inside
/// [`bias_act_rows`] it is compiled for that function's SIMD level).
#[inline(always)]
fn add_rows(x: &mut [f32], bias: &[f32]) {
    for row in x.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
    }
}

/// What the last of [`run_blocks`]' blocks computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum LastBlock {
    /// Every token's output, as the earlier blocks (what [`LastBlock::ClassToken`] is tested against).
    #[cfg_attr(not(test), allow(dead_code))]
    AllTokens,
    /// Each image's class token only (its first row): the image embedding reads nothing else, so the last
    /// block's queries, attention, output projection and MLP run on those rows alone (every token's keys and
    /// values are still computed). The same numbers as running the block on every row, to rounding; the other
    /// rows of `x` are left holding the block's input.
    ClassToken,
    /// MaskCLIP's value path in place of attention (`x + out_proj(v_proj(ln_1(x)))`), MLP kept, on every row.
    ValuePath,
}

/// Runs `blocks` on the token rows `x` (`[batch · tokens, width]`, in place), the last one as `last` says.
pub(super) fn run_blocks(
    blocks: &[VisionBlock],
    x: &mut [f32],
    batch: usize,
    tokens: usize,
    last: LastBlock,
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
        let is_last = bi + 1 == blocks.len();
        if is_last && last == LastBlock::ClassToken {
            class_token_block(blk, x, batch, tokens, &mut s);
            break;
        }
        crate::kernels::layer_norm_rows(x, w, &blk.ln1.0, &blk.ln1.1, blk.eps, &mut s.normed);
        if is_last && last == LastBlock::ValuePath {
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

/// The block `blk` for each image's class token (row `b · tokens` of `x`, written back in place): layer norm and
/// keys and values for every token (the class token attends to all of them), then the query, attention, output
/// projection and MLP for the `batch` class rows alone. Skips ~80 % of the block's multiply-adds.
fn class_token_block(
    blk: &VisionBlock,
    x: &mut [f32],
    batch: usize,
    tokens: usize,
    s: &mut Scratch,
) {
    let (w, hid, heads) = (blk.width, blk.hidden, blk.heads);
    let (rows, d) = (batch * tokens, w / heads);
    crate::kernels::layer_norm_rows(x, w, &blk.ln1.0, &blk.ln1.1, blk.eps, &mut s.normed);
    // Keys and values of every token, `[rows, 2·width]`: the stacked weights' last two column blocks.
    let kv = &mut s.qkv[..rows * 2 * w];
    gemm(
        rows,
        2 * w,
        w,
        &s.normed,
        &blk.qkv_weight[w..],
        3 * w,
        kv,
        false,
    );
    bias_act(kv, &blk.qkv_bias[w..], None);
    let kv = &s.qkv[..rows * 2 * w];
    let class_rows = |from: &[f32]| -> Vec<f32> {
        let mut out = buffers::take(batch * w);
        for (b, row) in out.chunks_exact_mut(w).enumerate() {
            row.copy_from_slice(&from[b * tokens * w..][..w]);
        }
        out
    };
    let mut class = class_rows(x);
    let mut normed = class_rows(&s.normed);
    let mut query = buffers::take(batch * w);
    gemm(
        batch,
        w,
        w,
        &normed,
        &blk.qkv_weight,
        3 * w,
        &mut query,
        false,
    );
    bias_act(&mut query, &blk.qkv_bias[..w], None);
    // softmax(q kᵀ / √d) v of each image's class query and head, over that image's tokens.
    let scale = 1.0 / (d as f32).sqrt();
    let mut attended = buffers::take(batch * w);
    attended
        .par_chunks_mut(w)
        .zip(query.par_chunks(w))
        .enumerate()
        .for_each_init(
            || vec![0f32; tokens],
            |scores, (b, (out, q))| {
                let image = &kv[b * tokens * 2 * w..];
                for head in 0..heads {
                    let hd = head * d;
                    let keys_values = (&image[hd..], &image[w + hd..], 2 * w);
                    let out = &mut out[hd..hd + d];
                    head_attention(&q[hd..], d, 1, keys_values, d, scale, scores, out);
                }
            },
        );
    // class += out_proj(attended); class += fc2(act(fc1(ln_2(class))))
    add_rows(&mut class, &blk.out_bias);
    gemm(batch, w, w, &attended, &blk.out_weight, w, &mut class, true);
    crate::kernels::layer_norm_rows(&class, w, &blk.ln2.0, &blk.ln2.1, blk.eps, &mut normed);
    let hidden = &mut s.hidden[..batch * hid];
    gemm(batch, hid, w, &normed, &blk.fc1_weight, hid, hidden, false);
    bias_act(hidden, &blk.fc1_bias, Some(blk.act));
    add_rows(&mut class, &blk.fc2_bias);
    gemm(batch, w, hid, hidden, &blk.fc2_weight, w, &mut class, true);
    for (b, row) in class.chunks_exact(w).enumerate() {
        x[b * tokens * w..][..w].copy_from_slice(row);
    }
    for buffer in [class, normed, query, attended] {
        buffers::recycle(buffer);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Random-weight blocks of `width` 64 (4 heads), hidden 128, from a fixed seed.
    fn blocks(count: usize) -> Vec<VisionBlock> {
        let mut state = 0x2545_f491_u64;
        let mut rand = |len: usize, scale: f32| -> Vec<f32> {
            (0..len)
                .map(|_| {
                    state = state
                        .wrapping_mul(6_364_136_223_846_793_005)
                        .wrapping_add(1);
                    ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * scale
                })
                .collect()
        };
        let (w, h) = (64, 128);
        (0..count)
            .map(|_| VisionBlock {
                ln1: (rand(w, 0.5).iter().map(|v| 1.0 + v).collect(), rand(w, 0.2)),
                qkv_weight: rand(w * 3 * w, 0.4),
                qkv_bias: rand(3 * w, 0.2),
                out_weight: rand(w * w, 0.4),
                out_bias: rand(w, 0.2),
                ln2: (rand(w, 0.5).iter().map(|v| 1.0 + v).collect(), rand(w, 0.2)),
                fc1_weight: rand(w * h, 0.4),
                fc1_bias: rand(h, 0.2),
                fc2_weight: rand(h * w, 0.3),
                fc2_bias: rand(w, 0.2),
                width: w,
                hidden: h,
                heads: 4,
                eps: 1e-5,
                act: Activation::QuickGelu,
            })
            .collect()
    }

    #[test]
    fn class_token_last_block_matches_the_full_block() {
        let (batch, tokens, w) = (3, 10, 64);
        let blocks = blocks(2);
        let input: Vec<f32> = (0..batch * tokens * w)
            .map(|i| ((i * 2_654_435_761) % 1_000) as f32 / 500.0 - 1.0)
            .collect();
        let mut full = input.clone();
        run_blocks(&blocks, &mut full, batch, tokens, LastBlock::AllTokens);
        let mut class = input.clone();
        run_blocks(&blocks, &mut class, batch, tokens, LastBlock::ClassToken);
        for b in 0..batch {
            let row = |x: &[f32]| x[b * tokens * w..][..w].to_vec();
            let (want, got) = (row(&full), row(&class));
            let worst = want
                .iter()
                .zip(&got)
                .map(|(a, c)| (a - c).abs())
                .fold(0f32, f32::max);
            let size = want.iter().fold(1f32, |m, v| m.max(v.abs()));
            assert!(
                worst < 1e-5 * size,
                "image {b}: class row off by {worst} (size {size})"
            );
            assert_ne!(row(&input), got, "image {b}: class row not computed");
        }
    }
}
