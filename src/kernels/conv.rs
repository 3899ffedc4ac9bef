//! Convolutions as shifted GEMMs on planar buffers, and 3 × 3 Winograd.

#[allow(unused_imports)]
use super::*;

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

    /// Convolves a planar input `[in, h, w]` with zero padding `pad` and stride 1 or 2; returns
    /// `([out, oh, ow], oh, ow)`. Small `in` goes through im2col (one GEMM of depth `k·k·in`); large `in`
    /// through one accumulated GEMM per tap over a shifted, strided view of the padded input (no copies;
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
    ) -> (Vec<f32>, usize, usize) {
        assert!(stride == 1 || stride == 2, "stride must be 1 or 2");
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
            let mut col = vec![0f32; depth * n];
            for t in 0..kk {
                let (ky, kx) = (t / k, t % k);
                for c in 0..self.in_ch {
                    let row = &mut col[(t * self.in_ch + c) * n..(t * self.in_ch + c + 1) * n];
                    for y in 0..oh {
                        let src = (c * hp + stride * y + ky) * wp + kx;
                        for xx in 0..ow {
                            row[y * ow + xx] = xp[src + stride * xx];
                        }
                    }
                }
            }
            let mut out = vec![0f32; self.out_ch * n];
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
            return (out, oh, ow);
        }
        // Phase images: stride 1 → the padded input itself; stride 2 → xp[c, 2i + a, 2j + b] for a, b ∈ {0, 1}.
        let (qh, qw) = (hp.div_ceil(stride), wp.div_ceil(stride));
        let slack = (k / stride + 1) * qw + k;
        let phases: Vec<Vec<f32>> = if stride == 1 {
            vec![pad_planar(x, self.in_ch, h, w, pad, wp, slack)]
        } else {
            let xp = pad_planar(x, self.in_ch, h, w, pad, wp, 0);
            (0..4)
                .map(|ph| {
                    let (a, b) = (ph / 2, ph % 2);
                    let mut q = vec![0f32; self.in_ch * qh * qw + slack];
                    for c in 0..self.in_ch {
                        for i in 0..qh {
                            let y = 2 * i + a;
                            if y >= hp {
                                continue;
                            }
                            for j in 0..qw {
                                let xx = 2 * j + b;
                                if xx < wp {
                                    q[(c * qh + i) * qw + j] = xp[(c * hp + y) * wp + xx];
                                }
                            }
                        }
                    }
                    q
                })
                .collect()
        };
        let n = oh * qw;
        let plane = qh * qw;
        let wsz = self.out_ch * self.in_ch;
        let mut wide = vec![0f32; self.out_ch * n];
        // Split the output channels over the threads: each block of rows is an independent product.
        let rows_per = self.out_ch.div_ceil(threads.max(1));
        let ic = self.in_ch;
        let run = |(bi, block): (usize, &mut [f32])| {
            let o0 = bi * rows_per;
            let rows = block.len() / n;
            for t in 0..kk {
                let (ky, kx) = (t / k, t % k);
                let phase = &phases[if stride == 1 {
                    0
                } else {
                    (ky % 2) * 2 + kx % 2
                }];
                let offset = (ky / stride) * qw + kx / stride;
                let lhs = &self.taps[t * wsz + o0 * ic..t * wsz + (o0 + rows) * ic];
                sgemm(
                    rows,
                    n,
                    ic,
                    lhs,
                    ic,
                    &phase[offset..],
                    plane,
                    1,
                    block,
                    t > 0,
                    1,
                );
            }
        };
        if threads > 1 {
            use rayon::prelude::*;
            wide.par_chunks_mut(rows_per * n).enumerate().for_each(run);
        } else {
            wide.chunks_mut(rows_per * n).enumerate().for_each(run);
        }
        let mut out = vec![0f32; self.out_ch * oh * ow];
        for (dst, src) in out.chunks_exact_mut(ow).zip(wide.chunks_exact(qw)) {
            dst.copy_from_slice(&src[..ow]);
        }
        (out, oh, ow)
    }
}

/// A 3 × 3, stride-1, pad-1 convolution by Winograd's minimal filtering F(2×2, 3×3): 16 GEMMs of
/// `[out, in] × [in, tiles]` instead of 9 of `[out, in] × [in, pixels]`, 2.25× fewer multiply-adds. Tiles are
/// processed in cache-sized blocks in parallel. Needs even output sizes.
#[derive(Debug, Clone)]
pub(crate) struct WinogradKernel {
    pub in_ch: usize,
    pub out_ch: usize,
    /// `[16][out, in]`: `G g Gᵀ` of every filter, by transform position.
    u: Vec<f32>,
}

/// Tile rows per work block of the Winograd convolution.
pub(super) const WINOGRAD_TILE_ROWS: usize = 2;

impl WinogradKernel {
    /// From PyTorch-layout `[out, in, 3, 3]` weights (already scaled).
    pub fn new(weight: &[f32], out_ch: usize, in_ch: usize) -> Self {
        assert_eq!(weight.len(), out_ch * in_ch * 9);
        let g = [
            [1.0f32, 0.0, 0.0],
            [0.5, 0.5, 0.5],
            [0.5, -0.5, 0.5],
            [0.0, 0.0, 1.0],
        ];
        let mut u = vec![0f32; 16 * out_ch * in_ch];
        for o in 0..out_ch {
            for i in 0..in_ch {
                let f = &weight[(o * in_ch + i) * 9..(o * in_ch + i + 1) * 9];
                // t = G f (4×3), then t Gᵀ (4×4)
                let mut t = [[0f32; 3]; 4];
                for (r, grow) in g.iter().enumerate() {
                    for c in 0..3 {
                        t[r][c] = grow[0] * f[c] + grow[1] * f[3 + c] + grow[2] * f[6 + c];
                    }
                }
                for r in 0..4 {
                    for (c, gcol) in g.iter().enumerate() {
                        let v = t[r][0] * gcol[0] + t[r][1] * gcol[1] + t[r][2] * gcol[2];
                        u[((r * 4 + c) * out_ch + o) * in_ch + i] = v;
                    }
                }
            }
        }
        WinogradKernel { in_ch, out_ch, u }
    }

    /// Convolves planar `[in, h, w]` (h, w even) with zero padding 1; returns `[out, h, w]`.
    pub fn forward(&self, x: &[f32], h: usize, w: usize, threads: usize) -> Vec<f32> {
        use rayon::prelude::*;
        assert!(
            h.is_multiple_of(2) && w.is_multiple_of(2),
            "Winograd F(2x2,3x3) needs even sizes"
        );
        let (ci, co) = (self.in_ch, self.out_ch);
        let (hp, wp) = (h + 2, w + 2);
        let xp = pad_planar(x, ci, h, w, 1, wp, 0);
        let (th, tw) = (h / 2, w / 2);
        let blocks = th.div_ceil(WINOGRAD_TILE_ROWS);
        let run_block = |blk: usize| -> (usize, Vec<f32>) {
            let ty0 = blk * WINOGRAD_TILE_ROWS;
            let rows = WINOGRAD_TILE_ROWS.min(th - ty0);
            let nt = rows * tw;
            // Input transform V[ξ][c][tile] = Bᵀ d B
            let mut v = vec![0f32; 16 * ci * nt];
            for c in 0..ci {
                let plane = &xp[c * hp * wp..(c + 1) * hp * wp];
                for r in 0..rows {
                    let y0 = 2 * (ty0 + r);
                    for tx in 0..tw {
                        let x0 = 2 * tx;
                        let mut d = [[0f32; 4]; 4];
                        for (i, drow) in d.iter_mut().enumerate() {
                            drow.copy_from_slice(
                                &plane[(y0 + i) * wp + x0..(y0 + i) * wp + x0 + 4],
                            );
                        }
                        // Bᵀ d (rows)
                        let mut t = [[0f32; 4]; 4];
                        for j in 0..4 {
                            t[0][j] = d[0][j] - d[2][j];
                            t[1][j] = d[1][j] + d[2][j];
                            t[2][j] = d[2][j] - d[1][j];
                            t[3][j] = d[1][j] - d[3][j];
                        }
                        let tile = r * tw + tx;
                        for (i, trow) in t.iter().enumerate() {
                            let vals = [
                                trow[0] - trow[2],
                                trow[1] + trow[2],
                                trow[2] - trow[1],
                                trow[1] - trow[3],
                            ];
                            for (j, val) in vals.iter().enumerate() {
                                v[((i * 4 + j) * ci + c) * nt + tile] = *val;
                            }
                        }
                    }
                }
            }
            // M[ξ] = U[ξ] · V[ξ]
            let mut m = vec![0f32; 16 * co * nt];
            for xi in 0..16 {
                sgemm(
                    co,
                    nt,
                    ci,
                    &self.u[xi * co * ci..(xi + 1) * co * ci],
                    ci,
                    &v[xi * ci * nt..(xi + 1) * ci * nt],
                    nt,
                    1,
                    &mut m[xi * co * nt..(xi + 1) * co * nt],
                    false,
                    1,
                );
            }
            // Output transform Aᵀ M A → [co, 2·rows, w]
            let mut out = vec![0f32; co * 2 * rows * w];
            for o in 0..co {
                for r in 0..rows {
                    for tx in 0..tw {
                        let tile = r * tw + tx;
                        let mv = |xi: usize| m[(xi * co + o) * nt + tile];
                        let mut t = [[0f32; 4]; 2];
                        #[allow(clippy::needless_range_loop)]
                        for j in 0..4 {
                            t[0][j] = mv(j) + mv(4 + j) + mv(8 + j);
                            t[1][j] = mv(4 + j) - mv(8 + j) - mv(12 + j);
                        }
                        for (i, trow) in t.iter().enumerate() {
                            let base = (o * 2 * rows + 2 * r + i) * w + 2 * tx;
                            out[base] = trow[0] + trow[1] + trow[2];
                            out[base + 1] = trow[1] - trow[2] - trow[3];
                        }
                    }
                }
            }
            (ty0, out)
        };
        let parts: Vec<(usize, Vec<f32>)> = if threads > 1 {
            (0..blocks).into_par_iter().map(run_block).collect()
        } else {
            (0..blocks).map(run_block).collect()
        };
        let mut out = vec![0f32; co * h * w];
        for (ty0, part) in parts {
            let rows2 = part.len() / (co * w);
            for o in 0..co {
                let dst = (o * h + 2 * ty0) * w;
                out[dst..dst + rows2 * w]
                    .copy_from_slice(&part[o * rows2 * w..(o + 1) * rows2 * w]);
            }
        }
        out
    }
}
