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
    let mut out = buffers::take(c * oh * ow);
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

/// `dst = k·src` (`first`) or `dst += k·src`: a tap of a blur pass (`0 + k·s` and `k·s` are the same number, so
/// assigning the first tap gives the sums of a zeroed start).
#[inline(always)]
fn accumulate(dst: &mut [f32], src: &[f32], k: f32, first: bool) {
    if first {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = k * s;
        }
    } else {
        for (d, s) in dst.iter_mut().zip(src) {
            *d += k * s;
        }
    }
}

/// `dst = Σ_t k[t]·src[t]` over four taps in one pass over `dst`, summed in tap order: the same roundings as
/// four [`accumulate`] passes (`((k₀s₀ + k₁s₁) + k₂s₂) + k₃s₃`, no fused multiply-add), a quarter of the loads
/// and stores of `dst`.
#[inline(always)]
fn four_taps(dst: &mut [f32], src: [&[f32]; 4], k: [f32; 4]) {
    let n = dst.len();
    let (s0, s1, s2, s3) = (&src[0][..n], &src[1][..n], &src[2][..n], &src[3][..n]);
    for ((((d, a), b), c), e) in dst.iter_mut().zip(s0).zip(s1).zip(s2).zip(s3) {
        *d = k[0] * a + k[1] * b + k[2] * c + k[3] * e;
    }
}

/// `dst = Σ_t k[t]·src(t)` over the taps in order: one pass for four taps, else one [`accumulate`] pass a tap.
#[inline(always)]
fn taps<'a>(dst: &mut [f32], k: &[f32], src: impl Fn(usize) -> &'a [f32]) {
    if let [k0, k1, k2, k3] = *k {
        four_taps(dst, [src(0), src(1), src(2), src(3)], [k0, k1, k2, k3]);
    } else {
        for (t, kv) in k.iter().enumerate() {
            accumulate(dst, src(t), *kv, t == 0);
        }
    }
}

multiversion! {
    /// One plane of [`blur_separable`]: the horizontal pass over zero-padded rows into `tmp` (`[hp, ow]`, its
    /// padding rows zeroed here), then the vertical pass into `dst` (`[oh, ow]`, overwritten). Every sum runs over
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
        // Only the padding rows of `tmp` stay zero; the first tap of each pass assigns, the others add.
        tmp[..pad * ow].iter_mut().for_each(|v| *v = 0.0);
        tmp[(pad + h) * ow..].iter_mut().for_each(|v| *v = 0.0);
        for y in 0..h {
            row[pad..pad + w].copy_from_slice(&src[y * w..(y + 1) * w]);
            let trow = &mut tmp[(y + pad) * ow..(y + pad + 1) * ow];
            if step == 1 {
                let row = &*row;
                taps(trow, k1, |t| &row[t..t + ow]);
            } else {
                // row[2·ox + t]: the even samples for even t, the odd ones for odd t.
                for (k, pair) in row[..2 * (wp / 2)].chunks_exact(2).enumerate() {
                    even[k] = pair[0];
                    odd[k] = pair[1];
                }
                if wp % 2 == 1 {
                    even[wp / 2] = row[wp - 1];
                }
                let (even, odd) = (&*even, &*odd);
                taps(trow, k1, |t| {
                    let from = if t % 2 == 0 { &even[t / 2..] } else { &odd[t / 2..] };
                    &from[..ow]
                });
            }
        }
        let tmp = &*tmp;
        for oy in 0..oh {
            let drow = &mut dst[oy * ow..(oy + 1) * ow];
            taps(drow, k1, |t| &tmp[(oy * step + t) * ow..(oy * step + t + 1) * ow]);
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

/// What a convolution applies to each output as it writes it (in cache, instead of a pass of its own over the
/// planar output): nothing, a bias per channel, or the StyleGAN2 activation `leaky_relu(x + bias[c], 0.2)·√2`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Epilogue<'a> {
    bias: Option<&'a [f32]>,
    positive: f32,
    negative: f32,
    gain: f32,
}

impl<'a> Epilogue<'a> {
    /// The raw convolution.
    pub(crate) const IDENTITY: Epilogue<'static> = Epilogue {
        bias: None,
        positive: 1.0,
        negative: 1.0,
        gain: 1.0,
    };

    /// `leaky_relu(x + bias[c], 0.2) · √2` per output channel `c`.
    pub(crate) fn bias_leaky_relu(bias: &'a [f32]) -> Self {
        let gain = std::f32::consts::SQRT_2;
        Epilogue {
            bias: Some(bias),
            positive: gain,
            negative: 0.2,
            gain,
        }
    }

    /// Only `+ bias[c]`.
    pub(crate) fn bias_only(bias: &'a [f32]) -> Self {
        Epilogue {
            bias: Some(bias),
            ..Epilogue::IDENTITY
        }
    }

    /// Whether this is [`Self::IDENTITY`].
    pub(crate) fn is_identity(&self) -> bool {
        self.bias.is_none() && self.positive == 1.0 && self.negative == 1.0 && self.gain == 1.0
    }

    /// The bias of output channel `c` (0 without one).
    #[inline(always)]
    pub(crate) fn bias(&self, c: usize) -> f32 {
        self.bias.and_then(|b| b.get(c)).copied().unwrap_or(0.0)
    }

    /// The epilogue of one output `v` of a channel whose [`Self::bias`] is `bias` (branch-free, so loops over
    /// it vectorise).
    #[inline(always)]
    pub(crate) fn apply(&self, v: f32, bias: f32) -> f32 {
        let y = v + bias;
        if y >= 0.0 {
            y * self.positive
        } else {
            y * self.negative * self.gain
        }
    }

    /// [`Self::apply`] over a run of one channel's outputs, in place.
    #[inline(always)]
    pub(crate) fn apply_run(&self, run: &mut [f32], bias: f32) {
        for v in run.iter_mut() {
            *v = self.apply(*v, bias);
        }
    }
}

multiversion! {
    /// `x *= factor`, element by element.
    pub(crate) fn scale_in_place(x: &mut [f32], factor: f32) {
        for v in x.iter_mut() {
            *v *= factor;
        }
    }
}
