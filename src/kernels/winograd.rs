//! 3 × 3, stride-1 convolutions by Winograd's minimal filtering: F(4×4, 3×3) where the sizes are multiples of 4,
//! else F(2×2, 3×3) on even sizes.

#[allow(unused_imports)]
use super::*;

/// A 3 × 3, stride-1, pad-1 convolution by Winograd's minimal filtering. F(4×4, 3×3) — 36 GEMMs of
/// `[out, in] × [in, tiles]` per 4 × 4 output tile, 4× fewer multiply-adds than the 9 shifted GEMMs — where
/// both sizes are multiples of 4; F(2×2, 3×3) (16 GEMMs per 2 × 2 tile, 2.25× fewer) where they are only even.
/// Tiles are processed in cache-sized blocks of tile rows, in parallel; the transforms are vectorised across
/// 8 neighbouring tiles of a row.
#[derive(Debug, Clone)]
pub(crate) struct WinogradKernel {
    pub in_ch: usize,
    pub out_ch: usize,
    /// `[16][out, in]`: `G g Gᵀ` of every filter for F(2×2, 3×3), by transform position.
    u2: Vec<f32>,
    /// `[36][out, in]`: the same for F(4×4, 3×3).
    u4: Vec<f32>,
}

/// Which tiled algorithm a block runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scheme {
    /// Stride 1, F(2×2, 3×3).
    F2,
    /// Stride 1, F(4×4, 3×3).
    F4,
}

impl Scheme {
    /// Output rows (and columns) per tile.
    fn tile(self) -> usize {
        match self {
            Scheme::F2 => 2,
            Scheme::F4 => 4,
        }
    }

    /// Transform points per axis.
    fn alpha(self) -> usize {
        match self {
            Scheme::F2 => 4,
            Scheme::F4 => 6,
        }
    }

    /// Tile rows per work block: a block's transformed input stays within a few hundred KB.
    fn tile_rows(self) -> usize {
        match self {
            Scheme::F2 => 2,
            Scheme::F4 => 1,
        }
    }
}

/// F(2×2, 3×3)'s filter transform `G` (4 × 3).
const G2: [[f64; 3]; 4] = [
    [1.0, 0.0, 0.0],
    [0.5, 0.5, 0.5],
    [0.5, -0.5, 0.5],
    [0.0, 0.0, 1.0],
];

/// F(4×4, 3×3)'s filter transform `G` (6 × 3, interpolation points 0, ±1, ±2; Lavin & Gray 2016).
const G4: [[f64; 3]; 6] = [
    [0.25, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
    [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
    [0.0, 0.0, 1.0],
];

/// `G f Gᵀ` of every `[out, in, 3, 3]` filter, laid out `[alpha²][out, in]` (computed in f64).
fn filter_transform<const A: usize>(
    g: &[[f64; 3]; A],
    weight: &[f32],
    out_ch: usize,
    in_ch: usize,
) -> Vec<f32> {
    let mut u = vec![0f32; A * A * out_ch * in_ch];
    for o in 0..out_ch {
        for i in 0..in_ch {
            let f = &weight[(o * in_ch + i) * 9..(o * in_ch + i + 1) * 9];
            // t = G f (A × 3), then t Gᵀ (A × A)
            let mut t = [[0f64; 3]; A];
            for (r, grow) in g.iter().enumerate() {
                for c in 0..3 {
                    t[r][c] = grow[0] * f[c] as f64
                        + grow[1] * f[3 + c] as f64
                        + grow[2] * f[6 + c] as f64;
                }
            }
            for r in 0..A {
                for (c, gcol) in g.iter().enumerate() {
                    let v = t[r][0] * gcol[0] + t[r][1] * gcol[1] + t[r][2] * gcol[2];
                    u[((r * A + c) * out_ch + o) * in_ch + i] = v as f32;
                }
            }
        }
    }
    u
}

impl WinogradKernel {
    /// From PyTorch-layout `[out, in, 3, 3]` weights (already scaled).
    pub fn new(weight: &[f32], out_ch: usize, in_ch: usize) -> Self {
        assert_eq!(weight.len(), out_ch * in_ch * 9);
        WinogradKernel {
            in_ch,
            out_ch,
            u2: filter_transform(&G2, weight, out_ch, in_ch),
            u4: filter_transform(&G4, weight, out_ch, in_ch),
        }
    }

    /// Whether [`Self::forward`] runs F(4×4, 3×3) on an `h × w` input (else F(2×2, 3×3)).
    pub fn uses_4x4_tiles(h: usize, w: usize) -> bool {
        h.is_multiple_of(4) && w.is_multiple_of(4)
    }

    /// Convolves planar `[in, h, w]` (h, w even) with zero padding 1, then applies `epilogue` to every output
    /// as it is written; returns `[out, h, w]`.
    pub fn forward(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        threads: usize,
        epilogue: Epilogue<'_>,
    ) -> Vec<f32> {
        assert!(
            h.is_multiple_of(2) && w.is_multiple_of(2),
            "Winograd convolution needs even sizes"
        );
        let scheme = if Self::uses_4x4_tiles(h, w) {
            Scheme::F4
        } else {
            Scheme::F2
        };
        self.forward_scheme(x, h, w, threads, epilogue, scheme)
    }

    /// [`Self::forward`] by the given algorithm.
    fn forward_scheme(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        threads: usize,
        epilogue: Epilogue<'_>,
        scheme: Scheme,
    ) -> Vec<f32> {
        let wp = w + 2;
        let xp = pad_planar(x, self.in_ch, h, w, 1, wp, 0);
        let tiles = Tiles {
            scheme,
            in_ch: self.in_ch,
            out_ch: self.out_ch,
            u: match scheme {
                Scheme::F2 => &self.u2,
                Scheme::F4 => &self.u4,
            },
            in_h: h + 2,
            in_w: wp,
            out_h: h,
            out_w: w,
        };
        let out = tiles.run(&xp, threads, epilogue);
        buffers::recycle(xp);
        out
    }
}

/// One tiled convolution to run: its algorithm, transformed filters and sizes (the input already padded).
struct Tiles<'a> {
    scheme: Scheme,
    in_ch: usize,
    out_ch: usize,
    u: &'a [f32],
    in_h: usize,
    in_w: usize,
    out_h: usize,
    out_w: usize,
}

impl Tiles<'_> {
    /// The blocked convolution of planar `x` (`[in, in_h, in_w]`) into `[out, out_h, out_w]`.
    fn run(&self, x: &[f32], threads: usize, epilogue: Epilogue<'_>) -> Vec<f32> {
        use rayon::prelude::*;
        let (ci, co) = (self.in_ch, self.out_ch);
        let (m, alpha, tile_rows) = (
            self.scheme.tile(),
            self.scheme.alpha(),
            self.scheme.tile_rows(),
        );
        let points = alpha * alpha;
        let (th, tw) = (self.out_h / m, self.out_w / m);
        let blocks = th.div_ceil(tile_rows);
        let mut out = buffers::take(co * self.out_h * self.out_w);
        let dst = SharedOut(out.as_mut_ptr(), out.len());
        let (ih, iw, oh, ow) = (self.in_h, self.in_w, self.out_h, self.out_w);
        let run_block = |blk: usize| {
            let ty0 = blk * tile_rows;
            let rows = tile_rows.min(th - ty0);
            let nt = rows * tw;
            let (vs, ms) = (point_stride(ci * nt), point_stride(co * nt));
            WINOGRAD_SCRATCH.with(|scratch| {
                let mut scratch = scratch.borrow_mut();
                let (v, mm) = scratch.split(points * vs, points * ms);
                input_transform(self.scheme, x, ci, ih, iw, ty0, rows, tw, v, vs);
                // M[ξ] = U[ξ] · V[ξ]
                for xi in 0..points {
                    sgemm_rows(
                        co,
                        nt,
                        ci,
                        &self.u[xi * co * ci..(xi + 1) * co * ci],
                        &v[xi * vs..xi * vs + ci * nt],
                        nt,
                        1,
                        &mut mm[xi * ms..xi * ms + co * nt],
                        false,
                        1,
                    );
                }
                // SAFETY: block `blk` writes only output rows m·ty0 .. m·(ty0 + rows) of every plane, which no
                // other block touches, and `out` outlives the parallel loop.
                let out = unsafe { dst.slice() };
                output_transform_of(
                    self.scheme,
                    mm,
                    co,
                    nt,
                    ms,
                    oh,
                    ow,
                    ty0,
                    rows,
                    tw,
                    epilogue,
                    out,
                );
            });
        };
        if threads > 1 {
            (0..blocks).into_par_iter().for_each(run_block);
        } else {
            (0..blocks).for_each(run_block);
        }
        out
    }
}

/// The distance (f32s) between two transform points' matrices of `len` values in a block's scratch: `len`
/// rounded up to an odd number of 64-byte cache lines. The transforms touch all 16 or 36 points' matrices in
/// turn; matrices a multiple of 4 KiB apart (conv1: 64 channels × 32 tiles = 8 KiB) fall in one L1 set and
/// evict one another, and alias in the store buffer's 4 KiB check. An odd number of lines apart, any 64 of them
/// fall in distinct sets.
fn point_stride(len: usize) -> usize {
    const LINE: usize = 16;
    let lines = len.div_ceil(LINE);
    (lines | 1) * LINE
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

/// Tiles per step of the Winograd transforms: one 256-bit vector of f32.
const LANES: usize = 8;

/// Splits `row` into its `P` phases (2 or 4): `phases[p·len + k] = row[P·k + p]`, zeros past the row's end.
/// The whole groups of `P` go through one loop over zipped outputs, which LLVM vectorises with shuffles.
#[inline(always)]
fn split_phases<const P: usize>(row: &[f32], phases: &mut [f32], len: usize) {
    let full = (row.len() / P).min(len);
    let groups = row[..P * full].chunks_exact(P);
    if P == 2 {
        let (p0, p1) = phases[..2 * len].split_at_mut(len);
        for ((a, b), g) in p0[..full].iter_mut().zip(&mut p1[..full]).zip(groups) {
            *a = g[0];
            *b = g[1];
        }
    } else {
        let (p0, rest) = phases[..4 * len].split_at_mut(len);
        let (p1, rest) = rest.split_at_mut(len);
        let (p2, p3) = rest.split_at_mut(len);
        for ((((a, b), c), d), g) in p0[..full]
            .iter_mut()
            .zip(&mut p1[..full])
            .zip(&mut p2[..full])
            .zip(&mut p3[..full])
            .zip(groups)
        {
            *a = g[0];
            *b = g[1];
            *c = g[2];
            *d = g[3];
        }
    }
    for p in 0..P {
        for k in full..len {
            phases[p * len + k] = row.get(P * k + p).copied().unwrap_or(0.0);
        }
    }
}

/// F(2×2, 3×3): `V[ξ][c][tile] = Bᵀ d B` for the tiles of tile rows `ty0 .. ty0 + rows` (tile `r·tw + tx`)
/// of the padded planar input `xp` (`[ci, hp, wp]`). Each input row is split into its even and odd columns,
/// so that every tile's 4 × 4 patch is read from contiguous runs across the row's tiles.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn input_transform_f2(
    xp: &[f32],
    ci: usize,
    hp: usize,
    wp: usize,
    ty0: usize,
    rows: usize,
    tw: usize,
    v: &mut [f32],
    vs: usize,
) {
    let nt = rows * tw;
    let len = tw + 1;
    let mut eo = vec![0f32; 8 * len];
    for c in 0..ci {
        let plane = &xp[c * hp * wp..(c + 1) * hp * wp];
        for r in 0..rows {
            let y0 = 2 * (ty0 + r);
            // even[i][k] = row_i[2k], odd[i][k] = row_i[2k + 1] for the 4 input rows of the tile row
            for i in 0..4 {
                let row = &plane[(y0 + i) * wp..(y0 + i + 1) * wp];
                split_phases::<2>(row, &mut eo[2 * i * len..(2 * i + 2) * len], len);
            }
            let lane = |i: usize, phase: usize, shift: usize| -> &[f32] {
                let base = (2 * i + phase) * len + shift;
                &eo[base..base + tw]
            };
            // d[i][j] over the tiles of the row: j = 0, 1, 2, 3 → even[k], odd[k], even[k + 1], odd[k + 1]
            let d: [[&[f32]; 4]; 4] =
                [0, 1, 2, 3].map(|i| [lane(i, 0, 0), lane(i, 1, 0), lane(i, 0, 1), lane(i, 1, 1)]);
            let base = r * tw;
            let mut tx = 0;
            while tx + LANES <= tw {
                input_tiles_f2::<LANES>(&d, tx, v, vs, c, nt, base);
                tx += LANES;
            }
            while tx < tw {
                input_tiles_f2::<1>(&d, tx, v, vs, c, nt, base);
                tx += 1;
            }
        }
    }
}

/// `L` values of neighbouring tiles, one per lane: the transforms below are written on these, so that every
/// operation is a plain loop over the lanes, which LLVM turns into one vector instruction.
#[derive(Clone, Copy)]
struct Lanes<const L: usize>([f32; L]);

impl<const L: usize> std::ops::Add for Lanes<L> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: Self) -> Self {
        for l in 0..L {
            self.0[l] += o.0[l];
        }
        self
    }
}

impl<const L: usize> std::ops::Sub for Lanes<L> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: Self) -> Self {
        for l in 0..L {
            self.0[l] -= o.0[l];
        }
        self
    }
}

impl<const L: usize> std::ops::Mul<f32> for Lanes<L> {
    type Output = Self;
    #[inline(always)]
    fn mul(mut self, k: f32) -> Self {
        for l in 0..L {
            self.0[l] *= k;
        }
        self
    }
}

impl<const L: usize> Lanes<L> {
    #[inline(always)]
    fn load(src: &[f32]) -> Self {
        let mut v = [0f32; L];
        v.copy_from_slice(&src[..L]);
        Lanes(v)
    }
}

/// `Bᵀ d` over 4 values for F(2×2, 3×3).
#[inline(always)]
fn bt2<const L: usize>(d: [Lanes<L>; 4]) -> [Lanes<L>; 4] {
    [d[0] - d[2], d[1] + d[2], d[2] - d[1], d[1] - d[3]]
}

/// `Bᵀ d` over 6 values for F(4×4, 3×3) (points 0, ±1, ±2).
#[inline(always)]
fn bt4<const L: usize>(d: [Lanes<L>; 6]) -> [Lanes<L>; 6] {
    let (p, q) = (d[4] - d[2], (d[3] - d[1]) * 2.0);
    [
        d[0] * 4.0 - d[2] * 5.0 + d[4],
        (d[3] + d[4]) - (d[1] + d[2]) * 4.0,
        (d[4] - d[3]) + (d[1] - d[2]) * 4.0,
        p + q,
        p - q,
        d[1] * 4.0 - d[3] * 5.0 + d[5],
    ]
}

/// `Aᵀ m` over 4 values for F(2×2, 3×3).
#[inline(always)]
fn at2<const L: usize>(m: [Lanes<L>; 4]) -> [Lanes<L>; 2] {
    [m[0] + m[1] + m[2], m[1] - m[2] - m[3]]
}

/// `Aᵀ m` over 6 values for F(4×4, 3×3).
#[inline(always)]
fn at4<const L: usize>(m: [Lanes<L>; 6]) -> [Lanes<L>; 4] {
    let (a, b) = (m[1] + m[2], m[1] - m[2]);
    let (c, d) = (m[3] + m[4], m[3] - m[4]);
    [m[0] + a + c, b + d * 2.0, a + c * 4.0, b + d * 8.0 + m[5]]
}

/// The input transform of `L` neighbouring tiles `tx .. tx + L` of one tile row, for a transform of `A` points
/// (`d[i][j]`: the tile patch's element (i, j) over the row's tiles), written to `v`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
#[allow(clippy::needless_range_loop)]
fn input_tiles<const A: usize, const L: usize>(
    d: &[[&[f32]; A]; A],
    bt: fn([Lanes<L>; A]) -> [Lanes<L>; A],
    tx: usize,
    v: &mut [f32],
    vs: usize,
    c: usize,
    nt: usize,
    base: usize,
) {
    // t = Bᵀ d (over rows, column by column)
    let mut t = [[Lanes([0f32; L]); A]; A];
    for j in 0..A {
        let mut col = [Lanes([0f32; L]); A];
        for i in 0..A {
            col[i] = Lanes::load(&d[i][j][tx..]);
        }
        for (i, value) in bt(col).into_iter().enumerate() {
            t[i][j] = value;
        }
    }
    // then t B (over columns, row by row)
    for (i, trow) in t.into_iter().enumerate() {
        for (j, value) in bt(trow).into_iter().enumerate() {
            let at = (i * A + j) * vs + c * nt + base + tx;
            v[at..at + L].copy_from_slice(&value.0);
        }
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn input_tiles_f2<const L: usize>(
    d: &[[&[f32]; 4]; 4],
    tx: usize,
    v: &mut [f32],
    vs: usize,
    c: usize,
    nt: usize,
    base: usize,
) {
    input_tiles::<4, L>(d, bt2::<L>, tx, v, vs, c, nt, base)
}

/// The input transform of tiles that start every 4 input columns (F(4×4, 3×3)'s 6 × 6 patches):
/// `V[ξ][c][tile] = Bᵀ d B` for tile rows `ty0 .. ty0 + rows` of planar `xp`
/// (`[ci, hp, wp]`). Each input row is split into its 4 column phases, so that element (i, j) of every tile's
/// patch is read from a contiguous run (phase `j mod 4`, shifted by `j / 4`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn input_transform_4_phases<const A: usize>(
    xp: &[f32],
    ci: usize,
    hp: usize,
    wp: usize,
    ty0: usize,
    rows: usize,
    tw: usize,
    v: &mut [f32],
    vs: usize,
    bt_lanes: fn([Lanes<LANES>; A]) -> [Lanes<LANES>; A],
    bt_one: fn([Lanes<1>; A]) -> [Lanes<1>; A],
) {
    let nt = rows * tw;
    let len = tw + 1;
    let mut ph = vec![0f32; A * 4 * len];
    for c in 0..ci {
        let plane = &xp[c * hp * wp..(c + 1) * hp * wp];
        for r in 0..rows {
            let y0 = 4 * (ty0 + r);
            for i in 0..A {
                let row = &plane[(y0 + i) * wp..(y0 + i + 1) * wp];
                split_phases::<4>(row, &mut ph[4 * i * len..(4 * i + 4) * len], len);
            }
            let lane = |i: usize, j: usize| -> &[f32] {
                let base = (4 * i + j % 4) * len + j / 4;
                &ph[base..base + tw]
            };
            let d: [[&[f32]; A]; A] = std::array::from_fn(|i| std::array::from_fn(|j| lane(i, j)));
            let base = r * tw;
            let mut tx = 0;
            while tx + LANES <= tw {
                input_tiles::<A, LANES>(&d, bt_lanes, tx, v, vs, c, nt, base);
                tx += LANES;
            }
            while tx < tw {
                input_tiles::<A, 1>(&d, bt_one, tx, v, vs, c, nt, base);
                tx += 1;
            }
        }
    }
}

multiversion! {
    /// The input transform of `scheme` for tile rows `ty0 .. ty0 + rows` (one dispatch to the SIMD level for
    /// both schemes).
    #[allow(clippy::too_many_arguments)]
    fn input_transform(
        scheme: Scheme,
        xp: &[f32],
        ci: usize,
        hp: usize,
        wp: usize,
        ty0: usize,
        rows: usize,
        tw: usize,
        v: &mut [f32],
        vs: usize,
    ) {
        match scheme {
            Scheme::F2 => input_transform_f2(xp, ci, hp, wp, ty0, rows, tw, v, vs),
            Scheme::F4 => {
                input_transform_4_phases::<6>(xp, ci, hp, wp, ty0, rows, tw, v, vs, bt4::<LANES>, bt4::<1>)
            }
        }
    }
}

/// The output transform of `L` neighbouring tiles of `A` points into `M` output rows and columns each:
/// `mv[ξ][tile ..]` in, `M` output rows (`dst`) of `M·L` columns from column `M·tx` out, each value passed
/// through `epilogue` (bias `bias`).
#[inline(always)]
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn output_tiles<const A: usize, const M: usize, const L: usize>(
    mv: &[&[f32]],
    at: fn([Lanes<L>; A]) -> [Lanes<L>; M],
    tile: usize,
    tx: usize,
    dst: &mut [&mut [f32]; M],
    epilogue: Epilogue<'_>,
    bias: f32,
) {
    // s = Aᵀ m (over rows, column by column)
    let mut s = [[Lanes([0f32; L]); A]; M];
    for j in 0..A {
        let mut col = [Lanes([0f32; L]); A];
        for i in 0..A {
            col[i] = Lanes::load(&mv[i * A + j][tile..]);
        }
        for (k, value) in at(col).into_iter().enumerate() {
            s[k][j] = value;
        }
    }
    // then s A (over columns), written interleaved
    for (srow, row) in s.into_iter().zip(dst.iter_mut()) {
        let vals = at(srow);
        let out = &mut row[M * tx..M * (tx + L)];
        for l in 0..L {
            for k in 0..M {
                out[M * l + k] = epilogue.apply(vals[k].0[l], bias);
            }
        }
    }
}

/// `Aᵀ M A` of every tile of the block (`A` points, `M × M` outputs a tile) into rows `M·ty0 .. M·(ty0 + rows)`
/// of the planar output `[co, h, w]`, through `epilogue`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn output_transform<const A: usize, const M: usize>(
    m: &[f32],
    co: usize,
    nt: usize,
    ms: usize,
    h: usize,
    w: usize,
    ty0: usize,
    rows: usize,
    tw: usize,
    epilogue: Epilogue<'_>,
    out: &mut [f32],
    at_lanes: fn([Lanes<LANES>; A]) -> [Lanes<LANES>; M],
    at_one: fn([Lanes<1>; A]) -> [Lanes<1>; M],
) {
    let points = A * A;
    for o in 0..co {
        let mut mv: [&[f32]; 36] = [&[]; 36];
        for (xi, slot) in mv.iter_mut().enumerate().take(points) {
            *slot = &m[xi * ms + o * nt..xi * ms + (o + 1) * nt];
        }
        let bias = epilogue.bias(o);
        for r in 0..rows {
            let y = M * (ty0 + r);
            let block = &mut out[(o * h + y) * w..(o * h + y + M) * w];
            let mut rows_out = block.chunks_exact_mut(w);
            let mut dst: [&mut [f32]; M] =
                std::array::from_fn(|_| rows_out.next().expect("M rows"));
            let mut tx = 0;
            while tx + LANES <= tw {
                output_tiles::<A, M, LANES>(
                    &mv,
                    at_lanes,
                    r * tw + tx,
                    tx,
                    &mut dst,
                    epilogue,
                    bias,
                );
                tx += LANES;
            }
            while tx < tw {
                output_tiles::<A, M, 1>(&mv, at_one, r * tw + tx, tx, &mut dst, epilogue, bias);
                tx += 1;
            }
        }
    }
}

multiversion! {
    /// The output transform of `scheme` ([`output_transform`]; one dispatch to the SIMD level for both).
    #[allow(clippy::too_many_arguments)]
    fn output_transform_of(
        scheme: Scheme,
        m: &[f32],
        co: usize,
        nt: usize,
        ms: usize,
        h: usize,
        w: usize,
        ty0: usize,
        rows: usize,
        tw: usize,
        epilogue: Epilogue<'_>,
        out: &mut [f32],
    ) {
        match scheme {
            Scheme::F2 => {
                output_transform::<4, 2>(m, co, nt, ms, h, w, ty0, rows, tw, epilogue, out, at2::<LANES>, at2::<1>)
            }
            Scheme::F4 => {
                output_transform::<6, 4>(m, co, nt, ms, h, w, ty0, rows, tw, epilogue, out, at4::<LANES>, at4::<1>)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::point_stride;

    #[test]
    fn transform_points_lie_an_odd_number_of_cache_lines_apart() {
        // conv1's block: 64 channels × 32 tiles = 2,048 values (8 KiB, 128 lines) → 129 lines.
        assert_eq!(point_stride(64 * 32), 129 * 16);
        // 100 values need 7 lines, already odd; 1 value one line.
        assert_eq!(point_stride(100), 7 * 16);
        assert_eq!(point_stride(1), 16);
        for len in 1..5000 {
            let s = point_stride(len);
            assert!(
                s >= len && s.is_multiple_of(16) && !(s / 16).is_multiple_of(2),
                "{len} -> {s}"
            );
            // so 36 points' matrices start in 36 different L1 sets (64 sets of 64-byte lines)
            let sets: std::collections::HashSet<usize> =
                (0..36).map(|p| (p * s / 16) % 64).collect();
            assert_eq!(sets.len(), 36);
        }
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// F(2×2) against F(4×4) on the encoder's conv1 (64 → 64, 128²), interleaved, one thread
    /// (`cargo test --release --lib winograd_tile_times -- --ignored --nocapture`); for tuning, not a check.
    #[test]
    #[ignore]
    fn winograd_tile_times() {
        let (c, h, w) = (64usize, 128usize, 128usize);
        let x: Vec<f32> = (0..c * h * w).map(|i| (i as f32 * 0.37).sin()).collect();
        let wt: Vec<f32> = (0..c * c * 9)
            .map(|i| (i as f32 * 0.11).cos() * 0.05)
            .collect();
        let k = WinogradKernel::new(&wt, c, c);
        let mut best = [f64::MAX; 2];
        for _ in 0..20 {
            for (slot, m) in [(0, 2), (1, 4)] {
                let t = std::time::Instant::now();
                for _ in 0..5 {
                    let scheme = if m == 4 { Scheme::F4 } else { Scheme::F2 };
                    buffers::recycle(k.forward_scheme(&x, h, w, 1, Epilogue::IDENTITY, scheme));
                }
                best[slot] = best[slot].min(t.elapsed().as_secs_f64() / 5.0 * 1e3);
            }
        }
        println!(
            "conv1 64->64 128x128, best of 20: F(2x2) {:.2} ms, F(4x4) {:.2} ms",
            best[0], best[1]
        );
    }
}
