//! Convolutions as shifted GEMMs on planar buffers (3 × 3 Winograd is in `winograd.rs`).

#[allow(unused_imports)]
use super::*;

/// Output columns (pixels of the wide output) per block of the shifted-GEMM convolution: 128 channels × 512
/// columns of sums are 256 KB, which stay in a core's L2 while all taps add to them.
const CONV_COLUMN_BLOCK: usize = 512;

/// A `k × k` convolution (cross-correlation, as PyTorch) with weights `[out, in, k, k]` reorganised per tap.
#[derive(Debug, Clone)]
pub(crate) struct ConvKernel {
    pub in_ch: usize,
    pub out_ch: usize,
    pub k: usize,
    /// `[k·k][out, in]`: the weight of each tap as a contiguous matrix.
    taps: Vec<f32>,
    /// `[out, k·k·in]` for the im2col path (column `tap·in + c`).
    im2col: Vec<f32>,
}

impl ConvKernel {
    /// From PyTorch-layout weights `[out, in, k, k]` (already scaled).
    pub fn new(weight: &[f32], out_ch: usize, in_ch: usize, k: usize) -> Self {
        let kk = k * k;
        assert_eq!(weight.len(), out_ch * in_ch * kk);
        let mut taps = vec![0f32; kk * out_ch * in_ch];
        let mut im2col = vec![0f32; out_ch * kk * in_ch];
        for o in 0..out_ch {
            for i in 0..in_ch {
                for t in 0..kk {
                    let v = weight[(o * in_ch + i) * kk + t];
                    taps[(t * out_ch + o) * in_ch + i] = v;
                    im2col[o * kk * in_ch + t * in_ch + i] = v;
                }
            }
        }
        ConvKernel {
            in_ch,
            out_ch,
            k,
            taps,
            im2col,
        }
    }

    /// A 1 × 1, stride-1 convolution of planar `[in, n]` into `out` (`[out, n]`): one GEMM straight on the
    /// input, which adds to `out` when `accumulate` (a residual sum computed by the GEMM itself).
    pub fn pointwise_into(
        &self,
        x: &[f32],
        n: usize,
        out: &mut [f32],
        accumulate: bool,
        threads: usize,
    ) {
        assert_eq!(self.k, 1, "pointwise_into needs a 1 x 1 kernel");
        assert_eq!(x.len(), self.in_ch * n);
        assert_eq!(out.len(), self.out_ch * n);
        sgemm_rows(
            self.out_ch,
            n,
            self.in_ch,
            &self.taps,
            x,
            n,
            1,
            out,
            accumulate,
            threads,
        );
    }

    /// Convolves a planar input `[in, h, w]` with zero padding `pad` and stride 1 or 2, applying `epilogue` to
    /// every output as it is written; returns `([out, oh, ow], oh, ow)`. 1 × 1 kernels at stride 1 without
    /// padding are one GEMM on the input; small `in` goes through im2col (one GEMM of depth `k·k·in`); large
    /// `in` through one accumulated GEMM per tap over a shifted, strided view of the padded input (no copies;
    /// stride 2 via the four polyphase components), computing a "wide" output with a few spare columns.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        stride: usize,
        pad: usize,
        threads: usize,
        epilogue: Epilogue<'_>,
    ) -> (Vec<f32>, usize, usize) {
        assert!(stride == 1 || stride == 2, "stride must be 1 or 2");
        if self.k == 1 && stride == 1 && pad == 0 {
            let mut out = buffers::take(self.out_ch * h * w);
            self.pointwise_into(x, h * w, &mut out, false, threads);
            apply_epilogue(&mut out, h * w, epilogue);
            return (out, h, w);
        }
        assert_eq!(x.len(), self.in_ch * h * w);
        let k = self.k;
        let (hp, wp) = (h + 2 * pad, w + 2 * pad);
        let oh = (hp - k) / stride + 1;
        let ow = (wp - k) / stride + 1;
        let kk = k * k;
        if self.in_ch * kk <= 64 {
            let xp = pad_planar(x, self.in_ch, h, w, pad, wp, 0);
            let depth = kk * self.in_ch;
            let n = oh * ow;
            let mut col = buffers::take(depth * n);
            for t in 0..kk {
                let (ky, kx) = (t / k, t % k);
                for c in 0..self.in_ch {
                    let row = &mut col[(t * self.in_ch + c) * n..(t * self.in_ch + c + 1) * n];
                    for (y, run) in row.chunks_exact_mut(ow).enumerate() {
                        let src = (c * hp + stride * y + ky) * wp + kx;
                        if stride == 1 {
                            run.copy_from_slice(&xp[src..src + ow]);
                        } else {
                            for (xx, v) in run.iter_mut().enumerate() {
                                *v = xp[src + stride * xx];
                            }
                        }
                    }
                }
            }
            let mut out = buffers::take(self.out_ch * n);
            sgemm(
                self.out_ch,
                n,
                depth,
                &self.im2col,
                depth,
                &col,
                n,
                1,
                &mut out,
                false,
                threads,
            );
            buffers::recycle(xp);
            buffers::recycle(col);
            apply_epilogue(&mut out, n, epilogue);
            return (out, oh, ow);
        }
        // Phase images: stride 1 → the padded input itself; stride 2 → xp[c, 2i + a, 2j + b] for a, b ∈ {0, 1}.
        let (qh, qw) = (hp.div_ceil(stride), wp.div_ceil(stride));
        let slack = (k / stride + 1) * qw + k;
        let phases: Vec<Vec<f32>> = if stride == 1 {
            vec![pad_planar(x, self.in_ch, h, w, pad, wp, slack)]
        } else {
            polyphase(x, self.in_ch, h, w, pad, slack)
        };
        let n = oh * qw;
        let plane = qh * qw;
        let wsz = self.out_ch * self.in_ch;
        let mut wide = buffers::take(self.out_ch * n);
        // Split the output channels over the threads: each block of rows is an independent product.
        let rows_per = self.out_ch.div_ceil(threads.max(1));
        let ic = self.in_ch;
        let run = |(bi, block): (usize, &mut [f32])| {
            let o0 = bi * rows_per;
            let rows = block.len() / n;
            // Blocks of columns outside, taps inside: a block's sums stay in cache while every tap adds to
            // them (tap by tap over whole rows, they streamed through memory once per tap).
            for j0 in (0..n).step_by(CONV_COLUMN_BLOCK) {
                let cols = CONV_COLUMN_BLOCK.min(n - j0);
                for t in 0..kk {
                    let (ky, kx) = (t / k, t % k);
                    let phase = &phases[if stride == 1 {
                        0
                    } else {
                        (ky % 2) * 2 + kx % 2
                    }];
                    let offset = (ky / stride) * qw + kx / stride;
                    let lhs = &self.taps[t * wsz + o0 * ic..t * wsz + (o0 + rows) * ic];
                    sgemm_strided(
                        rows,
                        cols,
                        ic,
                        lhs,
                        ic,
                        &phase[offset + j0..],
                        plane,
                        1,
                        &mut block[j0..],
                        n,
                        t > 0,
                        1,
                    );
                }
            }
        };
        if threads > 1 {
            use rayon::prelude::*;
            wide.par_chunks_mut(rows_per * n).enumerate().for_each(run);
        } else {
            wide.chunks_mut(rows_per * n).enumerate().for_each(run);
        }
        let mut out = buffers::take(self.out_ch * oh * ow);
        copy_narrow(&wide, qw, &mut out, oh, ow, epilogue);
        buffers::recycle(wide);
        phases.into_iter().for_each(buffers::recycle);
        (out, oh, ow)
    }
}

/// The four polyphase components `q[2a + b][c, i, j] = xp[c, 2i + a, 2j + b]` of the zero-padded (`pad`) planar
/// input `x` (`[c, h, w]`), each `[c, ⌈hp/2⌉, ⌈wp/2⌉]` (zeros past the padded input) plus `slack` zeros.
fn polyphase(x: &[f32], c: usize, h: usize, w: usize, pad: usize, slack: usize) -> Vec<Vec<f32>> {
    let (hp, wp) = (h + 2 * pad, w + 2 * pad);
    let (qh, qw) = (hp.div_ceil(2), wp.div_ceil(2));
    // Every element is written once: the data rows below, the padding rows and the slack as zeros here.
    let mut q: Vec<Vec<f32>> = (0..4).map(|_| buffers::take(c * qh * qw + slack)).collect();
    for (phase, buf) in q.iter_mut().enumerate() {
        for ch in 0..c {
            for i in 0..qh {
                let yp = 2 * i + phase / 2;
                if yp < pad || yp >= pad + h {
                    buf[(ch * qh + i) * qw..(ch * qh + i + 1) * qw].fill(0.0);
                }
            }
        }
        buf[c * qh * qw..].fill(0.0);
    }
    let mut row = vec![0f32; 2 * qw];
    for ch in 0..c {
        for y in 0..h {
            let yp = y + pad;
            row[pad..pad + w].copy_from_slice(&x[(ch * h + y) * w..(ch * h + y + 1) * w]);
            let at = (ch * qh + yp / 2) * qw;
            let (first, rest) = q.split_at_mut(2 * (yp % 2) + 1);
            let (even, odd) = (&mut first[2 * (yp % 2)], &mut rest[0]);
            for ((e, o), pair) in even[at..at + qw]
                .iter_mut()
                .zip(odd[at..at + qw].iter_mut())
                .zip(row.chunks_exact(2))
            {
                *e = pair[0];
                *o = pair[1];
            }
        }
    }
    q
}

multiversion! {
    /// `epilogue` over planar `[c, n]`, in place.
    fn apply_epilogue(planar: &mut [f32], n: usize, epilogue: Epilogue<'_>) {
        if n == 0 || epilogue.is_identity() {
            return;
        }
        for (c, plane) in planar.chunks_exact_mut(n).enumerate() {
            epilogue.apply_run(plane, epilogue.bias(c));
        }
    }
}

multiversion! {
    /// The first `ow` of every `qw` columns of the wide planar output `wide` (`[c, oh, qw]`) into `out`
    /// (`[c, oh, ow]`), through `epilogue`.
    fn copy_narrow(wide: &[f32], qw: usize, out: &mut [f32], oh: usize, ow: usize, epilogue: Epilogue<'_>) {
        for (r, (dst, src)) in out.chunks_exact_mut(ow).zip(wide.chunks_exact(qw)).enumerate() {
            dst.copy_from_slice(&src[..ow]);
            if !epilogue.is_identity() {
                epilogue.apply_run(dst, epilogue.bias(r / oh));
            }
        }
    }
}
