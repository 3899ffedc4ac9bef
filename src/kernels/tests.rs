//! Tests of the kernels module.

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
        let (got, gh, gw) =
            ConvKernel::new(&wt, o, c, k).forward(&x, h, w, stride, pad, 1, Epilogue::IDENTITY);
        assert_eq!((gh, gw), (oh, ow));
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-4, "c={c} stride={stride}: {a} vs {b}");
        }
    }
}

#[test]
fn winograd_matches_reference() {
    // 4 × 4 tiles (both sizes multiples of 4, with and without a partial vector of 8 tiles), 2 × 2 tiles
    // (only even), on 1 and 2 threads.
    for (c, o, h, w) in [(20, 7, 12, 8), (9, 5, 8, 40), (20, 7, 10, 6), (3, 4, 4, 12)] {
        let x: Vec<f32> = (0..c * h * w)
            .map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5)
            .collect();
        let wt: Vec<f32> = (0..o * c * 9)
            .map(|i| ((i * 104729) % 89) as f32 / 89.0 - 0.5)
            .collect();
        let (want, _, _) = conv_ref(&x, c, h, w, &wt, o, 3, 1, 1);
        assert_eq!(
            WinogradKernel::uses_4x4_tiles(h, w),
            h % 4 == 0 && w % 4 == 0
        );
        for threads in [1, 2] {
            let got = WinogradKernel::new(&wt, o, c).forward(&x, h, w, threads, Epilogue::IDENTITY);
            assert_eq!(got.len(), want.len());
            for (a, b) in got.iter().zip(&want) {
                assert!((a - b).abs() < 1e-4, "{h}x{w}: {a} vs {b}");
            }
        }
    }
}

#[test]
fn epilogues_apply_the_bias_and_activation_by_hand() {
    let bias = [0.5f32, -1.0];
    let act = Epilogue::bias_leaky_relu(&bias);
    let g = std::f32::consts::SQRT_2;
    // leaky_relu(x + b, 0.2)·√2: 1 + 0.5 → 1.5·√2; 0.25 − 1 → −0.75·0.2·√2
    assert_eq!(act.apply(1.0, act.bias(0)), 1.5 * g);
    assert_eq!(act.apply(0.25, act.bias(1)), -0.75 * 0.2 * g);
    assert_eq!(act.bias(5), 0.0);
    let only = Epilogue::bias_only(&bias);
    assert_eq!(only.apply(-3.0, only.bias(0)), -2.5);
    assert!(Epilogue::IDENTITY.is_identity() && !only.is_identity());
    assert_eq!(Epilogue::IDENTITY.apply(-3.0, 0.0), -3.0);
    // A convolution with the activation fused gives the numbers of the raw one with it applied after.
    let (c, o, h, w) = (6, 2, 8, 8);
    let x: Vec<f32> = (0..c * h * w).map(|i| (i as f32 * 0.37).sin()).collect();
    let wt: Vec<f32> = (0..o * c * 9).map(|i| (i as f32 * 0.11).cos()).collect();
    let wino = WinogradKernel::new(&wt, o, c);
    let fused = wino.forward(&x, h, w, 1, act);
    let mut after = wino.forward(&x, h, w, 1, Epilogue::IDENTITY);
    for (ch, plane) in after.chunks_exact_mut(h * w).enumerate() {
        act.apply_run(plane, act.bias(ch));
    }
    assert_eq!(fused, after);
    let conv = ConvKernel::new(&wt, o, c, 3);
    for (stride, pad) in [(1, 1), (2, 0)] {
        let (fused, _, _) = conv.forward(&x, h, w, stride, pad, 1, act);
        let (mut after, oh, ow) = conv.forward(&x, h, w, stride, pad, 1, Epilogue::IDENTITY);
        for (ch, plane) in after.chunks_exact_mut(oh * ow).enumerate() {
            act.apply_run(plane, act.bias(ch));
        }
        assert_eq!(fused, after, "stride {stride}");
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

/// The separable blur summed tap by tap over zero-padded rows, then over rows, in tap order: the sums
/// [`blur_separable`] must reproduce bit for bit, whichever way it groups its loads.
fn blur_tap_by_tap(x: &[f32], h: usize, w: usize, k: &[f32], pad: usize, step: usize) -> Vec<f32> {
    let (hp, wp) = (h + 2 * pad, w + 2 * pad);
    let (oh, ow) = (
        (hp + 1 - k.len()).div_ceil(step),
        (wp + 1 - k.len()).div_ceil(step),
    );
    let at = |y: usize, xx: usize| {
        let (y, xx) = (y as isize - pad as isize, xx as isize - pad as isize);
        let inside = (0..h as isize).contains(&y) && (0..w as isize).contains(&xx);
        if inside {
            x[y as usize * w + xx as usize]
        } else {
            0.0
        }
    };
    let mut rows = vec![0f32; hp * ow];
    for y in 0..hp {
        for ox in 0..ow {
            let mut sum = k[0] * at(y, ox * step);
            for (t, kv) in k.iter().enumerate().skip(1) {
                sum += kv * at(y, ox * step + t);
            }
            rows[y * ow + ox] = sum;
        }
    }
    let mut out = vec![0f32; oh * ow];
    for oy in 0..oh {
        for ox in 0..ow {
            let mut sum = k[0] * rows[oy * step * ow + ox];
            for (t, kv) in k.iter().enumerate().skip(1) {
                sum += kv * rows[(oy * step + t) * ow + ox];
            }
            out[oy * ow + ox] = sum;
        }
    }
    out
}

#[test]
fn separable_blur_is_bit_exact_against_a_tap_by_tap_sum() {
    let (c, h, w) = (3, 9, 37);
    let x: Vec<f32> = (0..c * h * w)
        .map(|i| (i as f32 * 0.37).sin() * 3.0)
        .collect();
    // Four taps take the one-pass path, five the tap-by-tap one; odd and even widths, both steps.
    for k in [
        vec![0.125f32, 0.375, 0.375, 0.125],
        vec![0.1, 0.2, 0.4, 0.2, 0.1],
    ] {
        for (pad, step) in [(2, 1), (1, 2), (2, 2), (0, 1)] {
            let (got, oh, ow) = blur_separable(&x, c, h, w, &k, pad, step);
            for ch in 0..c {
                let want = blur_tap_by_tap(&x[ch * h * w..(ch + 1) * h * w], h, w, &k, pad, step);
                let plane = &got[ch * oh * ow..(ch + 1) * oh * ow];
                let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(plane),
                    bits(&want),
                    "{} taps, pad {pad}, step {step}",
                    k.len()
                );
            }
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

#[test]
fn dispatch_picks_a_level_only_when_every_feature_it_uses_is_there() {
    use crate::core::cpu::CpuFeatures;
    let none = CpuFeatures::default();
    let avx2_fma = CpuFeatures {
        avx: true,
        avx2: true,
        fma: true,
        ..none
    };
    let avx512 = CpuFeatures {
        avx512f: true,
        ..avx2_fma
    };
    assert_eq!(Simd::select(&none), Simd::Baseline);
    if cfg!(target_arch = "x86_64") {
        assert_eq!(Simd::select(&avx2_fma), Simd::Avx2Fma);
        assert_eq!(Simd::select(&avx512), Simd::Avx512);
        // AVX-512F without FMA (a hypervisor may hide it): the AVX-512 kernels also use FMA, so not them; nor
        // the AVX2 ones.
        let no_fma = CpuFeatures {
            fma: false,
            ..avx512
        };
        assert_eq!(Simd::select(&no_fma), Simd::Baseline);
        // AVX-512F without AVX2 (compiled with both): baseline.
        let no_avx2 = CpuFeatures {
            avx2: false,
            ..avx512
        };
        assert_eq!(Simd::select(&no_avx2), Simd::Baseline);
        assert_eq!(
            Simd::select(&CpuFeatures {
                avx: false,
                ..avx2_fma
            }),
            Simd::Baseline
        );
    } else {
        assert_eq!(Simd::select(&avx512), Simd::Baseline);
    }
    // This CPU's choice never needs a feature it lacks.
    let here = CpuFeatures::detect();
    match Simd::select(&here) {
        Simd::Avx512 => assert!(here.avx512f && here.avx2 && here.fma),
        Simd::Avx2Fma => assert!(here.avx2 && here.fma),
        Simd::Baseline => {}
    }
}

/// The levels this CPU can run, baseline first.
fn runnable_levels() -> Vec<Simd> {
    let best = Simd::select(&crate::core::cpu::CpuFeatures::detect());
    [Simd::Baseline, Simd::Avx2Fma, Simd::Avx512]
        .into_iter()
        .take(match best {
            Simd::Baseline => 1,
            Simd::Avx2Fma => 2,
            Simd::Avx512 => 3,
        })
        .collect()
}

#[test]
fn every_level_gives_the_portable_numbers() {
    let (c, h, w) = (6, 18, 14);
    let x: Vec<f32> = (0..c * h * w)
        .map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5)
        .collect();
    let wt: Vec<f32> = (0..5 * c * 9)
        .map(|i| ((i * 104729) % 89) as f32 / 89.0 - 0.5)
        .collect();
    let blur = [0.125f32, 0.375, 0.375, 0.125];
    let run = || {
        let (b1, _, _) = blur_separable(&x, c, h, w, &blur, 2, 1);
        let (b2, _, _) = blur_separable(&x, c, h, w, &blur, 1, 2);
        let wino = WinogradKernel::new(&wt, 5, c).forward(&x, h, w, 1, Epilogue::IDENTITY);
        (b1, b2, wino)
    };
    let baseline = with_simd(Simd::Baseline, run);
    for level in runnable_levels() {
        // Plain loops vectorised per level: the same numbers to the bit.
        assert_eq!(with_simd(level, run), baseline, "{level:?}");
    }
    // The short-text panels use FMA where the CPU has it: the same numbers to rounding.
    let (k, m) = (37, 3);
    let xs: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
    let wts: Vec<f32> = (0..k * 40).map(|i| (i as f32 * 0.11).cos()).collect();
    let panel = &pack_column_panels(&wts, k, 40)[..k * PANEL_COLUMNS];
    let product = || {
        let mut out = vec![0f32; m * PANEL_COLUMNS];
        few_rows_matmul(&xs, k, panel, &mut out);
        out
    };
    let plain = with_simd(Simd::Baseline, product);
    for level in runnable_levels() {
        for (a, b) in with_simd(level, product).iter().zip(&plain) {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "{level:?}: {a} vs {b}"
            );
        }
    }
}

#[test]
fn row_sines_and_cosines_match_the_standard_library() {
    // Both signs, every octant, near multiples of π/4, the positional encoding's range (up to 2⁹ × a few
    // metres), beyond the reduction's limit, and non-finite arguments.
    let mut x: Vec<f32> = (-4000..4000).map(|i| i as f32 * 0.0137).collect();
    x.extend((0..64).map(|k| k as f32 * std::f32::consts::FRAC_PI_4));
    x.extend([
        0.0,
        -0.0,
        1e-30,
        3000.7,
        -8191.9,
        8192.5,
        -1.0e5,
        3.0e7,
        f32::NAN,
        f32::INFINITY,
    ]);
    let (mut s, mut c) = (vec![0f32; x.len()], vec![0f32; x.len()]);
    sin_cos_into(&x, &mut s, &mut c);
    for (i, &v) in x.iter().enumerate() {
        let (ws, wc) = v.sin_cos();
        if !v.is_finite() {
            assert!(s[i].is_nan() && c[i].is_nan(), "{v}");
            continue;
        }
        assert!(
            (s[i] - ws).abs() <= 4e-7 * (1.0 + v.abs() / 1000.0),
            "sin {v}: {} vs {ws}",
            s[i]
        );
        assert!(
            (c[i] - wc).abs() <= 4e-7 * (1.0 + v.abs() / 1000.0),
            "cos {v}: {} vs {wc}",
            c[i]
        );
    }
    // Beyond ±8192 the standard library's own numbers.
    assert_eq!(s[x.len() - 3], 3.0e7f32.sin());
}
