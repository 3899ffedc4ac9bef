//! Strided SGEMM on the `gemm` crate, row-parallel products and weight layouts.

#[allow(unused_imports)]
use super::*;

/// Row-major `c[m×n] (+)= a[m×k] · B`, where `a` has row stride `a_rs` (column stride 1), `B[k×n]` is read
/// from `b` with strides `b_rs` (between its k rows) and `b_cs` (between its n columns), and `c` has row
/// stride `n`. `threads` > 1 splits the product over rayon's pool.
#[allow(clippy::too_many_arguments)]
pub(crate) fn sgemm(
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
    sgemm_strided(m, n, k, a, a_rs, b, b_rs, b_cs, c, n, accumulate, threads)
}

/// [`sgemm`] into a block of a wider matrix: `c` has row stride `c_rs ≥ n` (columns `n ..` of each row are
/// left alone).
#[allow(clippy::too_many_arguments)]
pub(crate) fn sgemm_strided(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    a_rs: usize,
    b: &[f32],
    b_rs: usize,
    b_cs: usize,
    c: &mut [f32],
    c_rs: usize,
    accumulate: bool,
    threads: usize,
) {
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    assert!(c_rs >= n, "sgemm: dst row stride below its width");
    assert!(a.len() > (m - 1) * a_rs + (k - 1), "sgemm: lhs too short");
    assert!(
        b.len() > (k - 1) * b_rs + (n - 1) * b_cs,
        "sgemm: rhs too short"
    );
    assert!(c.len() >= (m - 1) * c_rs + n, "sgemm: dst too short");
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
            c_rs as isize,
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

/// [`sgemm`] with `a`'s rows contiguous (row stride `k`): `c[m×n] (+)= a[m×k] · B`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn sgemm_rows(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    b: &[f32],
    b_rs: usize,
    b_cs: usize,
    c: &mut [f32],
    accumulate: bool,
    threads: usize,
) {
    sgemm(m, n, k, a, k, b, b_rs, b_cs, c, accumulate, threads)
}

/// Below this many multiply-adds a layer runs on one thread (splitting costs more than it saves).
pub(crate) const PARALLEL_MIN_MACS: usize = 1 << 18;

/// `y [n, out] += x [n, in] · w` (fill `y` with zeros, or with [`bias_rows`], first) for in-major weights
/// `w [in, out]` (row-major; [`in_major`] turns an `[out, in]` layer into it): a 1 × 1 convolution of an
/// interleaved map, or a linear layer on rows. With
/// `threads > 1` and enough work, blocks of rows in parallel, each one single-threaded GEMM (the GEMM's own
/// threading costs more than it saves on these small products). In-major weights are what the GEMM reads
/// without re-packing them for every block of rows (out-major ones cost a third of a 128 × 128 EfficientNet
/// pass in packing).
pub(crate) fn rows_matmul(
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
pub(crate) fn bias_rows(bias: &[f32], rows: usize) -> Vec<f32> {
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
pub(crate) fn in_major(w: &[f32], out_ch: usize, in_ch: usize) -> Vec<f32> {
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
pub(crate) fn pad_planar(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    pad: usize,
    wp: usize,
    slack: usize,
) -> Vec<f32> {
    let hp = h + 2 * pad;
    // Every element is written once: the padding zeros and the rows (no zero fill first).
    let mut out = buffers::take(c * hp * wp + slack);
    for ch in 0..c {
        let plane = &mut out[ch * hp * wp..(ch + 1) * hp * wp];
        plane[..pad * wp].fill(0.0);
        plane[(pad + h) * wp..].fill(0.0);
        for y in 0..h {
            let row = &mut plane[(y + pad) * wp..(y + pad + 1) * wp];
            row[pad..pad + w].copy_from_slice(&x[(ch * h + y) * w..(ch * h + y + 1) * w]);
            // The few padding columns one by one (a `fill` here was a library memset call per row).
            for i in (0..pad).chain(pad + w..wp) {
                row[i] = 0.0;
            }
        }
    }
    out[c * hp * wp..].fill(0.0);
    out
}
