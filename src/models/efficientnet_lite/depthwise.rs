//! The depthwise convolutions on interleaved buffers, with the SIMD level of crate::kernels::simd.

#[allow(unused_imports)]
use super::*;

/// Channels per register block of the depthwise loop: 64 (eight independent 8-lane accumulators, so the adds
/// of successive taps overlap), then blocks of 16 (EfficientNet-Lite's depthwise widths are multiples of 16);
/// the rest of a row, if any, runs scalar.
pub(super) const DEPTHWISE_BLOCK: usize = 64;
pub(super) const DEPTHWISE_TAIL_BLOCK: usize = 16;

/// One depthwise convolution to run: shapes (TensorFlow "same" padding before the first row / column),
/// tap-major weights, bias, the interleaved input and whether ReLU6 follows.
pub(super) struct DepthwiseRun<'a> {
    pub(super) k: usize,
    pub(super) stride: usize,
    pub(super) channels: usize,
    pub(super) h: usize,
    pub(super) w: usize,
    pub(super) pad_y: usize,
    pub(super) pad_x: usize,
    pub(super) taps: &'a [f32],
    pub(super) bias: &'a [f32],
    pub(super) x: &'a [f32],
    pub(super) relu6: bool,
}

/// The instruction set the depthwise loop runs with: fused multiply-adds with AVX-512 or AVX2 where the CPU has
/// them (the default build targets plain x86-64).
#[derive(Clone, Copy)]
pub(super) enum DepthwiseKernel {
    Plain,
    #[cfg(target_arch = "x86_64")]
    Avx2Fma,
    #[cfg(target_arch = "x86_64")]
    Avx512Fma,
}

impl DepthwiseKernel {
    /// The kernel for [`crate::kernels::simd`]'s level (the one SIMD dispatch point).
    pub(super) fn best() -> Self {
        match crate::kernels::simd() {
            #[cfg(target_arch = "x86_64")]
            crate::kernels::Simd::Avx512 => Self::Avx512Fma,
            #[cfg(target_arch = "x86_64")]
            crate::kernels::Simd::Avx2Fma => Self::Avx2Fma,
            _ => Self::Plain,
        }
    }

    /// Output row `oy` (`[ow, channels]`) of the convolution.
    pub(super) fn row(self, run: &DepthwiseRun, oy: usize, out: &mut [f32]) {
        match self {
            Self::Plain => depthwise_row::<false>(run, oy, out),
            // SAFETY: `best` chose these only where the CPU has the features they are compiled for.
            #[cfg(target_arch = "x86_64")]
            Self::Avx2Fma => unsafe { depthwise_row_avx2(run, oy, out) },
            #[cfg(target_arch = "x86_64")]
            Self::Avx512Fma => unsafe { depthwise_row_avx512(run, oy, out) },
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) fn depthwise_row_avx2(run: &DepthwiseRun, oy: usize, out: &mut [f32]) {
    depthwise_row::<true>(run, oy, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
pub(super) fn depthwise_row_avx512(run: &DepthwiseRun, oy: usize, out: &mut [f32]) {
    // (The closure inherits this function's target features.)
    depthwise_row_with::<true>(run, oy, out, |inside, c0, o| {
        depthwise_block64_avx512(run, inside, c0, o)
    })
}

/// [`depthwise_block`] for 64 channels in four 16-lane registers (LLVM's auto-vectoriser keeps to 8 lanes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(super) fn depthwise_block64_avx512(
    run: &DepthwiseRun,
    inside: &[(usize, usize)],
    c0: usize,
    o: &mut [f32],
) {
    use std::arch::x86_64::*;
    const B: usize = 64;
    let c = run.channels;
    let load = |v: &[f32], at: usize| {
        let v = &v[at..at + B];
        // SAFETY: `v` holds the 64 values read (the slice above is bounds-checked).
        unsafe {
            [
                _mm512_loadu_ps(v.as_ptr()),
                _mm512_loadu_ps(v.as_ptr().add(16)),
                _mm512_loadu_ps(v.as_ptr().add(32)),
                _mm512_loadu_ps(v.as_ptr().add(48)),
            ]
        }
    };
    let mut acc = load(run.bias, c0);
    for &(t, at) in inside {
        let (tw, xv) = (load(run.taps, t * c + c0), load(run.x, at + c0));
        for j in 0..4 {
            acc[j] = _mm512_fmadd_ps(tw[j], xv[j], acc[j]);
        }
    }
    if run.relu6 {
        let (zero, six) = (_mm512_setzero_ps(), _mm512_set1_ps(6.0));
        for a in acc.iter_mut() {
            *a = _mm512_min_ps(_mm512_max_ps(*a, zero), six);
        }
    }
    let o = &mut o[c0..c0 + B];
    for (j, a) in acc.iter().enumerate() {
        // SAFETY: `o` holds 64 values (bounds-checked above).
        unsafe { _mm512_storeu_ps(o.as_mut_ptr().add(16 * j), *a) };
    }
}

/// One output row of a depthwise convolution: per output pixel, the taps inside the image, then the
/// channels in register blocks ([`depthwise_block`]) and a scalar tail. `FUSED`: fused multiply-adds (only
/// where the CPU has them: `f32::mul_add` is a slow library call otherwise).
#[inline(always)]
pub(super) fn depthwise_row<const FUSED: bool>(run: &DepthwiseRun, oy: usize, out: &mut [f32]) {
    depthwise_row_with::<FUSED>(run, oy, out, |inside, c0, o| {
        depthwise_block::<DEPTHWISE_BLOCK, FUSED>(run, inside, c0, o)
    })
}

/// [`depthwise_row`] with the 64-channel block given (`block(inside, c0, pixel)`).
#[inline(always)]
pub(super) fn depthwise_row_with<const FUSED: bool>(
    run: &DepthwiseRun,
    oy: usize,
    out: &mut [f32],
    block: impl Fn(&[(usize, usize)], usize, &mut [f32]),
) {
    let (k, s, c) = (run.k, run.stride, run.channels);
    let (taps, bias, x) = (run.taps, run.bias, run.x);
    let top = (oy * s) as isize - run.pad_y as isize;
    for (ox, o) in out.chunks_exact_mut(c).enumerate() {
        let left = (ox * s) as isize - run.pad_x as isize;
        let kx_lo = (-left).max(0) as usize;
        let kx_hi = ((run.w as isize - left).min(k as isize)).max(0) as usize;
        // (tap index, input offset) of every tap inside the image.
        let mut inside = [(0usize, 0usize); MAX_DEPTHWISE_TAPS];
        let mut count = 0;
        for ky in 0..k {
            let iy = top + ky as isize;
            if iy < 0 || iy >= run.h as isize {
                continue;
            }
            for kx in kx_lo..kx_hi {
                let ix = (left + kx as isize) as usize;
                inside[count] = (ky * k + kx, (iy as usize * run.w + ix) * c);
                count += 1;
            }
        }
        let inside = &inside[..count];
        let mut c0 = 0;
        while c0 + DEPTHWISE_BLOCK <= c {
            block(inside, c0, o);
            c0 += DEPTHWISE_BLOCK;
        }
        while c0 + DEPTHWISE_TAIL_BLOCK <= c {
            depthwise_block::<DEPTHWISE_TAIL_BLOCK, FUSED>(run, inside, c0, o);
            c0 += DEPTHWISE_TAIL_BLOCK;
        }
        for (j, o) in o.iter_mut().enumerate().skip(c0) {
            let v = inside
                .iter()
                .fold(bias[j], |a, &(t, at)| a + taps[t * c + j] * x[at + j]);
            *o = if run.relu6 { v.clamp(0.0, 6.0) } else { v };
        }
    }
}

/// `o[c0..c0 + B]` = the bias plus the sum over `inside` (tap index, input offset) of tap weights × inputs
/// (then clamped to [0, 6] with ReLU6), channels `c0..c0 + B`, accumulated in a fixed-size block (registers).
#[inline(always)]
pub(super) fn depthwise_block<const B: usize, const FUSED: bool>(
    run: &DepthwiseRun,
    inside: &[(usize, usize)],
    c0: usize,
    o: &mut [f32],
) {
    let (taps, bias, x, c) = (run.taps, run.bias, run.x, run.channels);
    let mut acc: [f32; B] = bias[c0..c0 + B].try_into().expect("block of B");
    for &(t, at) in inside {
        let tw: &[f32; B] = taps[t * c + c0..t * c + c0 + B]
            .try_into()
            .expect("block of B");
        let xv: &[f32; B] = x[at + c0..at + c0 + B].try_into().expect("block of B");
        for j in 0..B {
            acc[j] = if FUSED {
                tw[j].mul_add(xv[j], acc[j])
            } else {
                acc[j] + tw[j] * xv[j]
            };
        }
    }
    if run.relu6 {
        acc.iter_mut().for_each(|a| *a = a.clamp(0.0, 6.0));
    }
    o[c0..c0 + B].copy_from_slice(&acc);
}
