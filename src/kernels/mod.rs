//! Hand-fused CPU kernels for the hot paths: strided SGEMM (the `gemm` crate candle itself uses), shifted-GEMM
//! convolutions and separable blurs on planar `[C, H, W]` f32 buffers, and the fused linear layer ([`linear`]).

pub mod linear;

/// Row-major `c[m×n] (+)= a[m×k] · B`, where `a` has row stride `a_rs` (column stride 1), `B[k×n]` is read
/// from `b` with strides `b_rs` (between its k rows) and `b_cs` (between its n columns), and `c` has row
/// stride `n`. `threads` > 1 splits the product over rayon's pool.
#[allow(clippy::too_many_arguments)]
pub fn sgemm(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    a_rs: usize,
    b: &[f32],
    b_rs: usize,
    b_cs: usize,
    c: &mut [f32],
    accumulate: bool,
    threads: usize,
) {
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    assert!(a.len() > (m - 1) * a_rs + (k - 1), "sgemm: lhs too short");
    assert!(
        b.len() > (k - 1) * b_rs + (n - 1) * b_cs,
        "sgemm: rhs too short"
    );
    assert!(c.len() >= m * n, "sgemm: dst too short");
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the asserts above bound every element addressed by these shapes and strides.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            1,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        )
    }
}

/// Below this many multiply-adds a layer runs on one thread (splitting costs more than it saves).
pub const PARALLEL_MIN_MACS: usize = 1 << 18;

/// `y [n, out] += x [n, in] · w` (fill `y` with zeros, or with [`bias_rows`], first) for in-major weights
/// `w [in, out]` (row-major; [`in_major`] turns an `[out, in]` layer into it): a 1 × 1 convolution of an
/// interleaved map, or a linear layer on rows. With
/// `threads > 1` and enough work, blocks of rows in parallel, each one single-threaded GEMM (the GEMM's own
/// threading costs more than it saves on these small products). In-major weights are what the GEMM reads
/// without re-packing them for every block of rows (out-major ones cost a third of a 128 × 128 EfficientNet
/// pass in packing).
pub fn rows_matmul(
    x: &[f32],
    in_ch: usize,
    w_in_major: &[f32],
    out_ch: usize,
    y: &mut [f32],
    threads: usize,
) {
    let n = x.len() / in_ch.max(1);
    let run = |(xs, ys): (&[f32], &mut [f32])| {
        let rows = xs.len() / in_ch;
        sgemm(
            rows, out_ch, in_ch, xs, in_ch, w_in_major, out_ch, 1, ys, true, 1,
        );
    };
    if threads > 1 && n >= 2 * threads && n * in_ch * out_ch >= PARALLEL_MIN_MACS {
        use rayon::prelude::*;
        let per = n.div_ceil(threads);
        x.par_chunks(per * in_ch)
            .zip(y.par_chunks_mut(per * out_ch))
            .for_each(run);
    } else {
        run((x, y));
    }
}

/// `rows` copies of `bias` one after the other (`[rows, bias.len()]` row-major): the start of a
/// [`rows_matmul`] with bias.
pub fn bias_rows(bias: &[f32], rows: usize) -> Vec<f32> {
    let total = rows * bias.len();
    let mut y = Vec::with_capacity(total);
    if rows > 0 {
        y.extend_from_slice(bias);
    }
    // Doubling copies: a few large moves rather than one per row.
    while y.len() < total {
        let n = y.len().min(total - y.len());
        y.extend_from_within(..n);
    }
    y
}

/// `[out, in]` row-major weights (PyTorch's layout) as `[in, out]` row-major, for [`rows_matmul`].
pub fn in_major(w: &[f32], out_ch: usize, in_ch: usize) -> Vec<f32> {
    assert_eq!(w.len(), out_ch * in_ch, "in_major: shape does not match");
    let mut t = vec![0f32; w.len()];
    for o in 0..out_ch {
        for i in 0..in_ch {
            t[i * out_ch + o] = w[o * in_ch + i];
        }
    }
    t
}

/// Zero-pads a planar image `[C, H, W]` by `pad` on every side into `[C, H + 2p, Wp]` with `Wp ≥ W + 2p`
/// (extra columns zero), plus `slack` trailing zeros so shifted views may run past the last plane.
pub fn pad_planar(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    pad: usize,
    wp: usize,
    slack: usize,
) -> Vec<f32> {
    let hp = h + 2 * pad;
    let mut out = vec![0f32; c * hp * wp + slack];
    for ch in 0..c {
        for y in 0..h {
            let src = &x[(ch * h + y) * w..(ch * h + y + 1) * w];
            let dst = (ch * hp + y + pad) * wp + pad;
            out[dst..dst + w].copy_from_slice(src);
        }
    }
    out
}

/// A `k × k` convolution (cross-correlation, as PyTorch) with weights `[out, in, k, k]` reorganised per tap.
#[derive(Debug, Clone)]
pub struct ConvKernel {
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
pub struct WinogradKernel {
    pub in_ch: usize,
    pub out_ch: usize,
    /// `[16][out, in]`: `G g Gᵀ` of every filter, by transform position.
    u: Vec<f32>,
}

/// Tile rows per work block of the Winograd convolution.
const WINOGRAD_TILE_ROWS: usize = 2;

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

/// Separable FIR blur of every plane of `[C, H, W]` with zero padding `pad`: `out = conv(x, outer(k, k))`,
/// output `[C, H + 2p - len + 1, W + 2p - len + 1]`. `row_stride` > 1 computes only every `row_stride`-th
/// output row and column (blur followed by subsampling). Planes run in parallel.
pub fn blur_separable(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    k1: &[f32],
    pad: usize,
    step: usize,
) -> (Vec<f32>, usize, usize) {
    use rayon::prelude::*;
    let len = k1.len();
    let (hp, wp) = (h + 2 * pad, w + 2 * pad);
    let (full_h, full_w) = (hp + 1 - len, wp + 1 - len);
    let oh = full_h.div_ceil(step);
    let ow = full_w.div_ceil(step);
    let mut out = vec![0f32; c * oh * ow];
    out.par_chunks_mut(oh * ow)
        .enumerate()
        .for_each(|(ch, dst)| {
            let src = &x[ch * h * w..(ch + 1) * h * w];
            // horizontal pass over zero-padded rows → tmp [hp, ow] (padding rows stay zero)
            let mut row = vec![0f32; wp];
            let mut tmp = vec![0f32; hp * ow];
            for y in 0..h {
                row[pad..pad + w].copy_from_slice(&src[y * w..(y + 1) * w]);
                let trow = &mut tmp[(y + pad) * ow..(y + pad + 1) * ow];
                for (ox, t) in trow.iter_mut().enumerate() {
                    let win = &row[ox * step..ox * step + len];
                    *t = win.iter().zip(k1).map(|(a, b)| a * b).sum();
                }
            }
            // vertical pass
            for oy in 0..oh {
                let drow = &mut dst[oy * ow..(oy + 1) * ow];
                for (t, kv) in k1.iter().enumerate() {
                    let srow = &tmp[(oy * step + t) * ow..(oy * step + t + 1) * ow];
                    for (d, s) in drow.iter_mut().zip(srow) {
                        *d += kv * s;
                    }
                }
            }
        });
    (out, oh, ow)
}

/// Factors a rank-1 `len × len` FIR kernel into its 1-D factor (`K = outer(f, f)`), or `None` if it is not
/// symmetric separable. The kernel is flipped first (upfirdn2d convolves).
pub fn separable_factor(kernel: &[f32], len: usize) -> Option<Vec<f32>> {
    let flipped: Vec<f32> = (0..len * len).map(|i| kernel[len * len - 1 - i]).collect();
    let total: f32 = flipped.iter().sum();
    if total <= 0.0 {
        return None;
    }
    let f: Vec<f32> = (0..len)
        .map(|i| flipped[i * len..(i + 1) * len].iter().sum::<f32>() / total.sqrt())
        .collect();
    let ok = (0..len).all(|i| (0..len).all(|j| (flipped[i * len + j] - f[i] * f[j]).abs() <= 1e-6));
    ok.then_some(f)
}

/// L2-normalises every pixel of a planar `[C, N]` buffer over its C channels, in place (eps 1e-12, as
/// `F.normalize`).
pub fn normalize_pixels(planar: &mut [f32], n: usize) {
    let mut norm = vec![0f32; n];
    for plane in planar.chunks_exact(n) {
        for (acc, v) in norm.iter_mut().zip(plane) {
            *acc += v * v;
        }
    }
    norm.iter_mut().for_each(|v| *v = 1.0 / v.sqrt().max(1e-12));
    for plane in planar.chunks_exact_mut(n) {
        for (v, inv) in plane.iter_mut().zip(&norm) {
            *v *= inv;
        }
    }
}

/// `leaky_relu(x + bias[c], 0.2) · √2` on planar `[C, N]`, in place.
pub fn bias_leaky_relu(x: &mut [f32], bias: &[f32], n: usize) {
    use rayon::prelude::*;
    let gain = std::f32::consts::SQRT_2;
    x.par_chunks_mut(n)
        .zip(bias.par_iter())
        .for_each(|(plane, b)| {
            for v in plane.iter_mut() {
                let y = *v + b;
                *v = if y >= 0.0 { y * gain } else { y * 0.2 * gain };
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bias_rows_repeat_the_bias_and_rows_matmul_adds_to_them() {
        for rows in [0, 1, 2, 5, 8] {
            let y = bias_rows(&[1.0, 2.0, 3.0], rows);
            assert_eq!(y, [1.0, 2.0, 3.0].repeat(rows));
        }
        // x [2, 2] · w with w = [[1, 2, 3], [4, 5, 6]] in-major ([in = 2, out = 3]), from `in_major` of the
        // [out, in] layout.
        let w = in_major(&[1.0, 4.0, 2.0, 5.0, 3.0, 6.0], 3, 2);
        assert_eq!(w, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let mut y = bias_rows(&[0.5, 0.5, 0.5], 2);
        rows_matmul(&[1.0, 0.0, 1.0, 1.0], 2, &w, 3, &mut y, 1);
        assert_eq!(y, [1.5, 2.5, 3.5, 5.5, 7.5, 9.5]);
    }

    /// Naive PyTorch-style conv2d for reference.
    #[allow(clippy::too_many_arguments)]
    fn conv_ref(
        x: &[f32],
        c: usize,
        h: usize,
        w: usize,
        wt: &[f32],
        o: usize,
        k: usize,
        stride: usize,
        pad: usize,
    ) -> (Vec<f32>, usize, usize) {
        let oh = (h + 2 * pad - k) / stride + 1;
        let ow = (w + 2 * pad - k) / stride + 1;
        let mut out = vec![0f32; o * oh * ow];
        for oc in 0..o {
            for y in 0..oh {
                for xx in 0..ow {
                    let mut acc = 0f32;
                    for ic in 0..c {
                        for ky in 0..k {
                            for kx in 0..k {
                                let iy = (y * stride + ky) as isize - pad as isize;
                                let ix = (xx * stride + kx) as isize - pad as isize;
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    acc += x[(ic * h + iy as usize) * w + ix as usize]
                                        * wt[((oc * c + ic) * k + ky) * k + kx];
                                }
                            }
                        }
                    }
                    out[(oc * oh + y) * ow + xx] = acc;
                }
            }
        }
        (out, oh, ow)
    }

    #[test]
    fn shifted_gemm_conv_matches_reference() {
        for (c, o, k, stride, pad, h, w) in [
            (3, 5, 3, 1, 1, 7, 6),
            (70, 4, 3, 1, 1, 5, 5),
            (70, 3, 3, 2, 0, 9, 9),
            (70, 3, 3, 2, 0, 8, 7),
            (2, 3, 3, 2, 0, 8, 8),
            (70, 6, 1, 1, 0, 4, 3),
        ] {
            let x: Vec<f32> = (0..c * h * w)
                .map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5)
                .collect();
            let wt: Vec<f32> = (0..o * c * k * k)
                .map(|i| ((i * 104729) % 89) as f32 / 89.0 - 0.5)
                .collect();
            let (want, oh, ow) = conv_ref(&x, c, h, w, &wt, o, k, stride, pad);
            let (got, gh, gw) = ConvKernel::new(&wt, o, c, k).forward(&x, h, w, stride, pad, 1);
            assert_eq!((gh, gw), (oh, ow));
            for (a, b) in got.iter().zip(&want) {
                assert!((a - b).abs() < 1e-4, "c={c} stride={stride}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn winograd_matches_reference() {
        let (c, o, h, w) = (20, 7, 10, 6);
        let x: Vec<f32> = (0..c * h * w)
            .map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5)
            .collect();
        let wt: Vec<f32> = (0..o * c * 9)
            .map(|i| ((i * 104729) % 89) as f32 / 89.0 - 0.5)
            .collect();
        let (want, _, _) = conv_ref(&x, c, h, w, &wt, o, 3, 1, 1);
        for threads in [1, 2] {
            let got = WinogradKernel::new(&wt, o, c).forward(&x, h, w, threads);
            for (a, b) in got.iter().zip(&want) {
                assert!((a - b).abs() < 1e-4, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn separable_blur_matches_2d() {
        let k1 = [1.0f32, 3.0, 3.0, 1.0];
        let k2: Vec<f32> = (0..16).map(|i| k1[i / 4] * k1[i % 4] / 64.0).collect();
        let f = separable_factor(&k2, 4).unwrap();
        assert!((f[0] - 0.125).abs() < 1e-7 && (f[1] - 0.375).abs() < 1e-7);
        let (h, w) = (6, 5);
        let x: Vec<f32> = (0..h * w).map(|i| (i as f32).sin()).collect();
        let (full, oh, ow) = blur_separable(&x, 1, h, w, &f, 2, 1);
        let (sub, sh, sw) = blur_separable(&x, 1, h, w, &f, 2, 2);
        assert_eq!((oh, ow, sh, sw), (7, 6, 4, 3));
        let (want, _, _) = conv_ref(&x, 1, h, w, &k2, 1, 4, 1, 2);
        for i in 0..oh * ow {
            assert!((full[i] - want[i]).abs() < 1e-5);
        }
        for y in 0..sh {
            for xx in 0..sw {
                assert!((sub[y * sw + xx] - full[2 * y * ow + 2 * xx]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn few_rows_matmul_matches_a_plain_sum() {
        // A partial panel, row groups of 4 plus a remainder, several panels.
        for (k, n) in [(5usize, 32usize), (37, 70), (384, 130)] {
            let w: Vec<f32> = (0..k * n)
                .map(|i| ((i * 7) % 11) as f32 / 11.0 - 0.5)
                .collect();
            let panels = super::pack_column_panels(&w, k, n);
            let pc = super::PANEL_COLUMNS;
            assert_eq!(panels.len(), n.div_ceil(pc) * k * pc);
            for m in 1..=9 {
                let xs: Vec<f32> = (0..m * k)
                    .map(|i| ((i * 13) % 17) as f32 / 17.0 - 0.4)
                    .collect();
                for (p, panel) in panels.chunks(k * pc).enumerate() {
                    let mut out = vec![f32::NAN; m * pc];
                    super::few_rows_matmul(&xs, k, panel, &mut out);
                    for r in 0..m {
                        for j in 0..pc {
                            let o = p * pc + j;
                            let want: f32 = if o < n {
                                (0..k).map(|c| xs[r * k + c] * w[c * n + o]).sum()
                            } else {
                                0.0
                            };
                            let got = out[r * pc + j];
                            assert!(
                                (got - want).abs() < 1e-4,
                                "k {k} n {n} m {m} row {r} col {o}: {got} vs {want}"
                            );
                        }
                    }
                }
            }
        }
    }
}

/// Which SIMD lernr's hand-written kernels use (here and in [`crate::models::efficientnet_lite`]): the one
/// dispatch point, detected once at run time (the binary itself targets the x86-64 baseline; the GEMMs of the
/// `gemm` crate dispatch on their own).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Simd {
    /// AVX-512F with FMA (the kernels compiled for it use both).
    Avx512,
    /// AVX2 with FMA.
    Avx2Fma,
    /// Plain x86-64 (SSE2) or another architecture.
    Baseline,
}

/// The [`Simd`] level of this CPU, detected on first use.
pub fn simd() -> Simd {
    use std::sync::OnceLock;
    static LEVEL: OnceLock<Simd> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Simd::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Simd::Avx2Fma;
            }
        }
        Simd::Baseline
    })
}

/// Columns per weight panel of [`few_rows_matmul`]: a tile of 4 rows × 32 columns is 16 eight-lane accumulators
/// (LLVM keeps 256-bit vectors on these CPUs), all in registers.
pub const PANEL_COLUMNS: usize = 32;

/// In-major weights `w` (`[k, n]` row-major) as column panels for [`few_rows_matmul`]: panel `p` holds columns
/// `32 p .. 32 p + 32` as a contiguous `[k, 32]` block (the last one zero-padded), so a panel is streamed front to
/// back instead of 128 bytes per `n`-wide row.
pub fn pack_column_panels(w: &[f32], k: usize, n: usize) -> Vec<f32> {
    assert_eq!(w.len(), k * n, "pack_column_panels: weights are not [k, n]");
    let panels = n.div_ceil(PANEL_COLUMNS);
    let mut out = vec![0f32; panels * k * PANEL_COLUMNS];
    for (p, panel) in out.chunks_mut(k * PANEL_COLUMNS).enumerate() {
        let (o0, width) = (p * PANEL_COLUMNS, PANEL_COLUMNS.min(n - p * PANEL_COLUMNS));
        for c in 0..k {
            panel[c * PANEL_COLUMNS..c * PANEL_COLUMNS + width]
                .copy_from_slice(&w[c * n + o0..c * n + o0 + width]);
        }
    }
    out
}

/// `out = xs · panel` for the rows `xs` (`[m, k]` row-major) and one weight panel of [`pack_column_panels`]
/// (`[k, 32]`): `out` is `[m, 32]` row-major (padded columns come out 0). Weight-streaming: each panel row is
/// loaded once for up to four input rows, every output lane its own accumulator (no horizontal sums, no dependency
/// chain per output). Meant for the few rows of a short text.
pub fn few_rows_matmul(xs: &[f32], k: usize, panel: &[f32], out: &mut [f32]) {
    let m = xs.len() / k.max(1);
    assert!(
        xs.len() == m * k && panel.len() == k * PANEL_COLUMNS && out.len() == m * PANEL_COLUMNS,
        "few_rows_matmul: shapes do not match"
    );
    match simd() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports the features, checked by `simd()`.
        Simd::Avx512 => unsafe { few_rows_avx512(xs, m, k, panel, out) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Simd::Avx2Fma => unsafe { few_rows_avx2(xs, m, k, panel, out) },
        _ => few_rows_body(xs, m, k, panel, out, false),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn few_rows_avx512(xs: &[f32], m: usize, k: usize, panel: &[f32], out: &mut [f32]) {
    few_rows_body(xs, m, k, panel, out, true)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn few_rows_avx2(xs: &[f32], m: usize, k: usize, panel: &[f32], out: &mut [f32]) {
    few_rows_body(xs, m, k, panel, out, true)
}

/// Row groups of 4 (then the rest).
#[inline(always)]
fn few_rows_body(xs: &[f32], m: usize, k: usize, panel: &[f32], out: &mut [f32], fused: bool) {
    for r0 in (0..m).step_by(4) {
        let rows = (m - r0).min(4);
        let x = &xs[r0 * k..(r0 + rows) * k];
        let dst = &mut out[r0 * PANEL_COLUMNS..(r0 + rows) * PANEL_COLUMNS];
        match rows {
            4 => few_rows_tile::<4>(x, k, panel, dst, fused),
            3 => few_rows_tile::<3>(x, k, panel, dst, fused),
            2 => few_rows_tile::<2>(x, k, panel, dst, fused),
            _ => few_rows_tile::<1>(x, k, panel, dst, fused),
        }
    }
}

/// One `R × 32` tile: `dst[r] = x_r · panel`.
#[inline(always)]
fn few_rows_tile<const R: usize>(x: &[f32], k: usize, panel: &[f32], dst: &mut [f32], fused: bool) {
    let mut acc = [[0f32; PANEL_COLUMNS]; R];
    for (c, wc) in panel.chunks_exact(PANEL_COLUMNS).enumerate().take(k) {
        for (r, a) in acc.iter_mut().enumerate() {
            let xv = x[r * k + c];
            for l in 0..PANEL_COLUMNS {
                a[l] = if fused {
                    xv.mul_add(wc[l], a[l])
                } else {
                    a[l] + xv * wc[l]
                };
            }
        }
    }
    for (a, d) in acc.iter().zip(dst.chunks_exact_mut(PANEL_COLUMNS)) {
        d.copy_from_slice(a);
    }
}
