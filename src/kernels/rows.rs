//! Element-wise and per-row helpers on contiguous f32 rows, written so that LLVM vectorises them.

/// `Σ f(v)`, summed in 8 lanes (then the lanes and the tail): one vector accumulator instead of a scalar
/// dependency chain, so ~8× faster than a plain fold; the order differs from a sequential sum by rounding only.
#[inline(always)]
fn sum_in_lanes(v: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    const LANES: usize = 8;
    let mut acc = [0f32; LANES];
    let chunks = v.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..LANES {
            acc[l] += f(c[l]);
        }
    }
    rest.iter().map(|&x| f(x)).sum::<f32>() + acc.iter().sum::<f32>()
}

/// `Σ v²`, summed in 8 lanes.
pub(crate) fn sum_squares(v: &[f32]) -> f32 {
    sum_in_lanes(v, |x| x * x)
}

/// `Σ v`, summed in 8 lanes.
pub(crate) fn sum_lanes(v: &[f32]) -> f32 {
    sum_in_lanes(v, |x| x)
}

/// Layer normalisation of each `width`-wide row of `x` into `out`: `(x − mean) / √(var + eps) · weight + bias`,
/// the (biased) variance from a second pass over the centred row, as PyTorch computes it. Rows in parallel.
pub(crate) fn layer_norm_rows(
    x: &[f32],
    width: usize,
    weight: &[f32],
    bias: &[f32],
    eps: f32,
    out: &mut [f32],
) {
    use rayon::prelude::*;
    assert!(
        width > 0 && x.len().is_multiple_of(width) && out.len() == x.len(),
        "layer_norm_rows: shapes do not match"
    );
    assert!(
        weight.len() == width && bias.len() == width,
        "layer_norm_rows: affine size"
    );
    let rows_per_task = (16_384 / width).max(1);
    out.par_chunks_mut(rows_per_task * width)
        .zip(x.par_chunks(rows_per_task * width))
        .for_each(|(o, xs)| {
            for (orow, row) in o.chunks_exact_mut(width).zip(xs.chunks_exact(width)) {
                let mean = sum_lanes(row) / width as f32;
                for (ov, xv) in orow.iter_mut().zip(row) {
                    *ov = xv - mean;
                }
                let rstd = 1.0 / (sum_squares(orow) / width as f32 + eps).sqrt();
                for ((ov, w), b) in orow.iter_mut().zip(weight).zip(bias) {
                    *ov = *ov * rstd * w + b;
                }
            }
        });
}

/// `eˣ` in plain f32 arithmetic that LLVM vectorises (no call to the math library, no branch): Cody–Waite
/// reduction by `ln 2` (the nearest integer found by adding and subtracting 1.5·2²³), Cephes' degree-6
/// polynomial of `expf` on the remainder, and the power of two built in the exponent bits. Relative error below
/// 3·10⁻⁷ (a unit test holds it to `f64::exp`); inputs are clamped to [−87.3, 88.3], so it gives ~1.2·10⁻³⁸
/// instead of 0 below and 2·10³⁸ instead of infinity above; NaN stays NaN.
#[inline(always)]
#[allow(clippy::excessive_precision)] // Cephes' coefficients, as published
pub(crate) fn exp_f32(x: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0; // 1.5 · 2²³: adding it rounds to an integer (to even)
    let x = x.clamp(-87.3, 88.3);
    let n = (x * std::f32::consts::LOG2_E + ROUND) - ROUND;
    let r = x - n * 0.693_359_375 - n * -2.121_944_4e-4;
    let p = ((((1.987_569_15e-4 * r + 1.398_199_95e-3) * r + 8.333_451_9e-3) * r
        + 4.166_579_59e-2)
        * r
        + 1.666_666_55e-1)
        * r
        + 5.000_000_12e-1;
    let y = p * (r * r) + r + 1.0;
    y * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

super::multiversion! {
    /// `row = softmax(scale · row)` in place (max subtracted first; [`exp_f32`], the sum in 8 lanes).
    pub(crate) fn softmax_scaled(row: &mut [f32], scale: f32) {
        let max = row.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
        for v in row.iter_mut() {
            *v = exp_f32((*v - max) * scale);
        }
        let inv = 1.0 / sum_lanes(row);
        row.iter_mut().for_each(|v| *v *= inv);
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn exp_f32_holds_to_f64s_exponential() {
        let mut worst = 0f64;
        for i in 0..=200_000 {
            let x = -87.0 + 175.0 * i as f32 / 200_000.0;
            let want = (x as f64).exp();
            let rel = ((super::exp_f32(x) as f64 - want) / want).abs();
            worst = worst.max(rel);
        }
        assert!(worst < 3e-7, "worst relative error {worst:e}");
        assert_eq!(super::exp_f32(0.0), 1.0);
        assert!((super::exp_f32(1.0) - std::f32::consts::E).abs() <= f32::EPSILON * 3.0);
        // Clamped, not infinite or zero; NaN passes through.
        assert!(super::exp_f32(1000.0).is_finite() && super::exp_f32(1000.0) > 1e38);
        let tiny = super::exp_f32(-1000.0);
        assert!(tiny > 0.0 && tiny < 2e-38);
        assert!(super::exp_f32(f32::NAN).is_nan());
    }

    #[test]
    fn sum_squares_matches_a_sequential_sum() {
        for n in [0usize, 1, 7, 8, 9, 128, 151] {
            let v: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let seq: f64 = v.iter().map(|&x| (x as f64) * (x as f64)).sum();
            let got = super::sum_squares(&v) as f64;
            assert!(
                (got - seq).abs() <= 1e-6 * seq.max(1.0),
                "n {n}: {got} vs {seq}"
            );
        }
        assert_eq!(super::sum_squares(&[3.0, 4.0]), 25.0);
        assert_eq!(super::sum_lanes(&[1.0; 19]), 19.0);
    }

    #[test]
    fn layer_norm_and_softmax_match_hand_computed_values() {
        // Row [1, 2, 3, 6]: mean 3, biased variance (4 + 1 + 0 + 9) / 4 = 3.5.
        let x = [1.0f32, 2.0, 3.0, 6.0, 5.0, 5.0, 5.0, 5.0];
        let mut out = [0f32; 8];
        super::layer_norm_rows(
            &x,
            4,
            &[1.0, 2.0, 1.0, 1.0],
            &[0.0, 0.0, 0.5, 0.0],
            1e-12,
            &mut out,
        );
        let s = 3.5f32.sqrt();
        let want = [-2.0 / s, -2.0 / s, 0.5, 3.0 / s, 0.0, 0.0, 0.5, 0.0];
        for (g, w) in out.iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{out:?}");
        }
        // softmax(0.5 · [0, 2 ln 3]) = [1/4, 3/4].
        let mut row = [0.0f32, 2.0 * 3f32.ln()];
        super::softmax_scaled(&mut row, 0.5);
        assert!(
            (row[0] - 0.25).abs() < 1e-6 && (row[1] - 0.75).abs() < 1e-6,
            "{row:?}"
        );
    }
}

/// Above this magnitude [`sin_cos_into`] hands an argument to the standard library: Cody–Waite reduction by
/// π/4 in three parts keeps f32 accuracy up to here (Cephes' `sinf`).
const SIN_COS_REDUCTION_LIMIT: f32 = 8192.0;

super::multiversion! {
    /// `sin[i], cos[i] = sin(x[i]), cos(x[i])` for whole rows at once: Cephes' single-precision algorithm (octant
    /// by `x·4/π`, a three-part Cody–Waite reduction, degree-7 and degree-8 polynomials), written branch-free
    /// so that the loop vectorises; within ~2 ulp of the standard library's, which takes arguments beyond
    /// ±8192 (and non-finite ones) instead.
    pub(crate) fn sin_cos_into(x: &[f32], sin: &mut [f32], cos: &mut [f32]) {
        const FOUR_OVER_PI: f32 = 1.273_239_5;
        const DP1: f32 = 0.785_156_25;
        const DP2: f32 = 2.418_756_5e-4;
        const DP3: f32 = 3.774_895e-8;
        assert!(sin.len() == x.len() && cos.len() == x.len(), "sin_cos_into: lengths differ");
        let mut far = false;
        for ((&v, s_out), c_out) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
            let a = v.abs();
            // NaN compares false: handed on too.
            let near = a <= SIN_COS_REDUCTION_LIMIT;
            far |= !near;
            let a = a.min(SIN_COS_REDUCTION_LIMIT);
            // the even octant j next above a·4/π, and z = a − j·π/4 in [−π/4, π/4]
            let mut j = (a * FOUR_OVER_PI) as i32;
            j += j & 1;
            let y = j as f32;
            let z = ((a - y * DP1) - y * DP2) - y * DP3;
            let zz = z * z;
            let ps = ((-1.951_529_6e-4 * zz + 8.332_161e-3) * zz - 1.666_665_5e-1) * zz * z + z;
            let pc = ((2.443_315_7e-5 * zz - 1.388_731_6e-3) * zz + 4.166_664_6e-2) * zz * zz - 0.5 * zz + 1.0;
            let swap = j & 2 != 0;
            let (s, c) = if swap { (pc, ps) } else { (ps, pc) };
            let s_neg = (j & 4 != 0) != (v < 0.0);
            let c_neg = (j + 2) & 4 != 0;
            *s_out = if s_neg { -s } else { s };
            *c_out = if c_neg { -c } else { c };
        }
        if far {
            for ((&v, s_out), c_out) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
                let near = v.abs() <= SIN_COS_REDUCTION_LIMIT;
                if !near {
                    (*s_out, *c_out) = v.sin_cos();
                }
            }
        }
    }
}
