//! Separable blurs, per-pixel normalisation and fused bias + leaky ReLU on planar buffers.

#[allow(unused_imports)]
use super::*;

/// Separable FIR blur of every plane of `[C, H, W]` with zero padding `pad`: `out = conv(x, outer(k, k))`,
/// output `[C, H + 2p - len + 1, W + 2p - len + 1]`. `row_stride` > 1 computes only every `row_stride`-th
/// output row and column (blur followed by subsampling). Planes run in parallel.
pub(crate) fn blur_separable(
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
    let mut out = buffers::take_zeroed(c * oh * ow);
    out.par_chunks_mut(oh * ow).enumerate().for_each_init(
        || {
            let half = wp.div_ceil(2) + 1;
            (
                vec![0f32; wp],
                [vec![0f32; half], vec![0f32; half]],
                vec![0f32; hp * ow],
            )
        },
        |(row, [even, odd], tmp), (ch, dst)| {
            let src = &x[ch * h * w..(ch + 1) * h * w];
            blur_plane(src, h, w, k1, pad, step, row, even, odd, tmp, dst, ow);
        },
    );
    (out, oh, ow)
}

multiversion! {
    /// One plane of [`blur_separable`]: the horizontal pass over zero-padded rows into `tmp` (`[hp, ow]`, its
    /// padding rows zero), then the vertical pass into `dst` (`[oh, ow]`, zeros on entry). Every sum runs over
    /// the taps in order, as a dot product of the window would. For `step` 2 each padded row is first split
    /// into its even and odd samples (zeros past the row's end), so both passes read contiguous runs.
    #[allow(clippy::too_many_arguments)]
    fn blur_plane(
        src: &[f32],
        h: usize,
        w: usize,
        k1: &[f32],
        pad: usize,
        step: usize,
        row: &mut [f32],
        even: &mut [f32],
        odd: &mut [f32],
        tmp: &mut [f32],
        dst: &mut [f32],
        ow: usize,
    ) {
        let wp = w + 2 * pad;
        let oh = dst.len() / ow.max(1);
        row.iter_mut().for_each(|v| *v = 0.0);
        tmp.iter_mut().for_each(|v| *v = 0.0);
        for y in 0..h {
            row[pad..pad + w].copy_from_slice(&src[y * w..(y + 1) * w]);
            let trow = &mut tmp[(y + pad) * ow..(y + pad + 1) * ow];
            if step == 1 {
                for (t, kv) in k1.iter().enumerate() {
                    for (d, s) in trow.iter_mut().zip(&row[t..t + ow]) {
                        *d += kv * s;
                    }
                }
            } else {
                // row[2·ox + t]: the even samples for even t, the odd ones for odd t.
                for (k, pair) in row[..2 * (wp / 2)].chunks_exact(2).enumerate() {
                    even[k] = pair[0];
                    odd[k] = pair[1];
                }
                if wp % 2 == 1 {
                    even[wp / 2] = row[wp - 1];
                }
                for (t, kv) in k1.iter().enumerate() {
                    let from = if t % 2 == 0 { &even[t / 2..] } else { &odd[t / 2..] };
                    for (d, s) in trow.iter_mut().zip(&from[..ow]) {
                        *d += kv * s;
                    }
                }
            }
        }
        for oy in 0..oh {
            let drow = &mut dst[oy * ow..(oy + 1) * ow];
            for (t, kv) in k1.iter().enumerate() {
                let srow = &tmp[(oy * step + t) * ow..(oy * step + t + 1) * ow];
                for (d, s) in drow.iter_mut().zip(srow) {
                    *d += kv * s;
                }
            }
        }
    }
}

/// Factors a rank-1 `len × len` FIR kernel into its 1-D factor (`K = outer(f, f)`), or `None` if it is not
/// symmetric separable. The kernel is flipped first (upfirdn2d convolves).
pub(crate) fn separable_factor(kernel: &[f32], len: usize) -> Option<Vec<f32>> {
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
pub(crate) fn normalize_pixels(planar: &mut [f32], n: usize) {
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
pub(crate) fn bias_leaky_relu(x: &mut [f32], bias: &[f32], n: usize) {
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
