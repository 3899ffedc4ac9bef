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
            let mut col = buffers::take(depth * n);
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
        let mut out = buffers::take(self.out_ch * oh * ow);
        for (dst, src) in out.chunks_exact_mut(ow).zip(wide.chunks_exact(qw)) {
            dst.copy_from_slice(&src[..ow]);
        }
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
    let mut q: Vec<Vec<f32>> = (0..4)
        .map(|_| buffers::take_zeroed(c * qh * qw + slack))
        .collect();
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
        let wp = w + 2;
        let xp = pad_planar(x, ci, h, w, 1, wp, 0);
        let (th, tw) = (h / 2, w / 2);
        let blocks = th.div_ceil(WINOGRAD_TILE_ROWS);
        let mut out = buffers::take(co * h * w);
        let dst = SharedOut(out.as_mut_ptr(), out.len());
        let run_block = |blk: usize| {
            let ty0 = blk * WINOGRAD_TILE_ROWS;
            let rows = WINOGRAD_TILE_ROWS.min(th - ty0);
            let nt = rows * tw;
            WINOGRAD_SCRATCH.with(|scratch| {
                let mut scratch = scratch.borrow_mut();
                let (v, m) = scratch.split(16 * ci * nt, 16 * co * nt);
                winograd_input_transform(&xp, ci, h + 2, wp, ty0, rows, tw, v);
                // M[ξ] = U[ξ] · V[ξ]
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
                // SAFETY: block `blk` writes only output rows 2·ty0 .. 2·(ty0 + rows) of every plane, which no
                // other block touches, and `out` outlives the parallel loop.
                let out = unsafe { dst.slice() };
                winograd_output_transform(m, co, nt, h, w, ty0, rows, tw, out);
            });
        };
        if threads > 1 {
            (0..blocks).into_par_iter().for_each(run_block);
        } else {
            (0..blocks).for_each(run_block);
        }
        buffers::recycle(xp);
        out
    }
}

/// The output buffer of [`WinogradKernel::forward`], shared by blocks that write disjoint rows.
#[derive(Clone, Copy)]
struct SharedOut(*mut f32, usize);
// SAFETY: the blocks write disjoint elements (see `WinogradKernel::forward`).
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}

impl SharedOut {
    /// # Safety
    /// Callers write disjoint elements only, while the buffer lives.
    #[allow(clippy::mut_from_ref)]
    unsafe fn slice(&self) -> &mut [f32] {
        // SAFETY: per the contract above.
        unsafe { std::slice::from_raw_parts_mut(self.0, self.1) }
    }
}

/// Per-thread scratch of the Winograd blocks (kept between calls: allocating it per block cost a page-fault
/// storm).
#[derive(Default)]
struct WinogradScratch {
    v: Vec<f32>,
    m: Vec<f32>,
}

impl WinogradScratch {
    fn split(&mut self, nv: usize, nm: usize) -> (&mut [f32], &mut [f32]) {
        if self.v.len() < nv {
            self.v.resize(nv, 0.0);
        }
        if self.m.len() < nm {
            self.m.resize(nm, 0.0);
        }
        (&mut self.v[..nv], &mut self.m[..nm])
    }
}

thread_local! {
    static WINOGRAD_SCRATCH: std::cell::RefCell<WinogradScratch> = Default::default();
}

multiversion! {
    /// `V[ξ][c][tile] = Bᵀ d B` for the tiles of tile rows `ty0 .. ty0 + rows` (tile `r·tw + tx`) of the padded
    /// planar input `xp` (`[ci, hp, wp]`). Vectorised across a tile row: each input row is split into its even
    /// and odd columns, so that every tile's 4 × 4 patch is read from contiguous runs.
    #[allow(clippy::too_many_arguments)]
    fn winograd_input_transform(
        xp: &[f32],
        ci: usize,
        hp: usize,
        wp: usize,
        ty0: usize,
        rows: usize,
        tw: usize,
        v: &mut [f32],
    ) {
        let nt = rows * tw;
        let mut eo = vec![0f32; 8 * (tw + 1)];
        for c in 0..ci {
            let plane = &xp[c * hp * wp..(c + 1) * hp * wp];
            for r in 0..rows {
                let y0 = 2 * (ty0 + r);
                // even[i][k] = row_i[2k], odd[i][k] = row_i[2k + 1] for the 4 input rows of the tile row
                for i in 0..4 {
                    let row = &plane[(y0 + i) * wp..(y0 + i + 1) * wp];
                    let (even, odd) = eo[2 * i * (tw + 1)..(2 * i + 2) * (tw + 1)].split_at_mut(tw + 1);
                    for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(row.chunks_exact(2)) {
                        *e = pair[0];
                        *o = pair[1];
                    }
                }
                let lane = |i: usize, odd: bool, shift: usize| -> &[f32] {
                    let base = (2 * i + odd as usize) * (tw + 1) + shift;
                    &eo[base..base + tw]
                };
                // d[i][j] over the tiles of the row: j = 0, 1, 2, 3 → even[k], odd[k], even[k + 1], odd[k + 1]
                let d: [[&[f32]; 4]; 4] = [0, 1, 2, 3].map(|i| {
                    [lane(i, false, 0), lane(i, true, 0), lane(i, false, 1), lane(i, true, 1)]
                });
                let base = r * tw;
                let mut tx = 0;
                while tx + LANES <= tw {
                    input_tiles::<LANES>(&d, tx, v, ci, c, nt, base);
                    tx += LANES;
                }
                while tx < tw {
                    input_tiles::<1>(&d, tx, v, ci, c, nt, base);
                    tx += 1;
                }
            }
        }
    }
}

/// Tiles per step of the Winograd transforms: one 256-bit vector of f32.
const LANES: usize = 8;

/// The input transform of `L` neighbouring tiles `tx .. tx + L` of one tile row (`d[i][j]`: the tile patch's
/// element (i, j) over the row's tiles), written to `v`. Plain loops over `L` lanes (no closures: LLVM keeps
/// them in vector registers).
#[inline(always)]
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn input_tiles<const L: usize>(
    d: &[[&[f32]; 4]; 4],
    tx: usize,
    v: &mut [f32],
    ci: usize,
    c: usize,
    nt: usize,
    base: usize,
) {
    let mut g = [[[0f32; L]; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            g[i][j].copy_from_slice(&d[i][j][tx..tx + L]);
        }
    }
    // t = Bᵀ d (over rows)
    let mut t = [[[0f32; L]; 4]; 4];
    for j in 0..4 {
        for l in 0..L {
            t[0][j][l] = g[0][j][l] - g[2][j][l];
            t[1][j][l] = g[1][j][l] + g[2][j][l];
            t[2][j][l] = g[2][j][l] - g[1][j][l];
            t[3][j][l] = g[1][j][l] - g[3][j][l];
        }
    }
    // then t B (over columns)
    for (i, trow) in t.iter().enumerate() {
        let mut vals = [[0f32; L]; 4];
        for l in 0..L {
            vals[0][l] = trow[0][l] - trow[2][l];
            vals[1][l] = trow[1][l] + trow[2][l];
            vals[2][l] = trow[2][l] - trow[1][l];
            vals[3][l] = trow[1][l] - trow[3][l];
        }
        for (j, val) in vals.iter().enumerate() {
            let at = ((i * 4 + j) * ci + c) * nt + base + tx;
            v[at..at + L].copy_from_slice(val);
        }
    }
}

/// The output transform of `L` neighbouring tiles: `mv[ξ][tile ..]` in, two output rows (`top`, `bottom`) of
/// `2 L` columns from column `2 tx` out.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn output_tiles<const L: usize>(
    mv: &[&[f32]; 16],
    tile: usize,
    tx: usize,
    top: &mut [f32],
    bottom: &mut [f32],
) {
    let mut g = [[0f32; L]; 16];
    for xi in 0..16 {
        g[xi].copy_from_slice(&mv[xi][tile..tile + L]);
    }
    let mut t = [[[0f32; L]; 4]; 2];
    for j in 0..4 {
        for l in 0..L {
            t[0][j][l] = g[j][l] + g[4 + j][l] + g[8 + j][l];
            t[1][j][l] = g[4 + j][l] - g[8 + j][l] - g[12 + j][l];
        }
    }
    for (trow, dst) in t.iter().zip([top, bottom]) {
        let (mut even, mut odd) = ([0f32; L], [0f32; L]);
        for l in 0..L {
            even[l] = trow[0][l] + trow[1][l] + trow[2][l];
            odd[l] = trow[1][l] - trow[2][l] - trow[3][l];
        }
        for (l, pair) in dst[2 * tx..2 * tx + 2 * L].chunks_exact_mut(2).enumerate() {
            pair[0] = even[l];
            pair[1] = odd[l];
        }
    }
}

multiversion! {
    /// `Aᵀ M A` of every tile of the block into rows `2·ty0 .. 2·(ty0 + rows)` of the planar output `[co, h, w]`.
    #[allow(clippy::too_many_arguments)]
    fn winograd_output_transform(
        m: &[f32],
        co: usize,
        nt: usize,
        h: usize,
        w: usize,
        ty0: usize,
        rows: usize,
        tw: usize,
        out: &mut [f32],
    ) {
        for o in 0..co {
            let mv: [&[f32]; 16] = std::array::from_fn(|xi| &m[(xi * co + o) * nt..(xi * co + o + 1) * nt]);
            for r in 0..rows {
                let (top, bottom) = out[(o * h + 2 * (ty0 + r)) * w..(o * h + 2 * (ty0 + r) + 2) * w].split_at_mut(w);
                let mut tx = 0;
                while tx + LANES <= tw {
                    output_tiles::<LANES>(&mv, r * tw + tx, tx, top, bottom);
                    tx += LANES;
                }
                while tx < tw {
                    output_tiles::<1>(&mv, r * tw + tx, tx, top, bottom);
                    tx += 1;
                }
            }
        }
    }
}
