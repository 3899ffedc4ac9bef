//! A linear layer on the project's SIMD kernels, shared by the transformer towers (CLIP, MiniLM).

use candle_core::Tensor;
use candle_nn::VarBuilder;

use super::clip::ClipActivation;

/// Rows up to which [`FastLinear`] streams the weights with dot products instead of a GEMM: a GEMM packs the
/// whole weight matrix per call, which dominates for a few text tokens.
const DOT_PATH_MAX_ROWS: usize = 8;

/// A linear layer `y = x Wᵀ + b` on the project's SIMD GEMM, over all leading dimensions at once (one large
/// product instead of one per batch element), with a weight-streaming path for a few rows.
#[derive(Debug, Clone)]
pub(crate) struct FastLinear {
    /// `[out, in]` row-major (as stored), or `[in, out]` when `in_major`.
    weight: Vec<f32>,
    /// Weights kept `[in, out]`: the GEMM then reads the rhs row by row, which packs faster (measured: ViT-B/32
    /// batch 8, 66 → 53 ms per image). The text tower keeps `[out, in]` for its one-pass dot path.
    in_major: bool,
    bias: Option<Vec<f32>>,
    in_dim: usize,
    out_dim: usize,
}

impl FastLinear {
    pub(crate) fn new(
        vb: VarBuilder,
        in_dim: usize,
        out_dim: usize,
        bias: bool,
        in_major: bool,
    ) -> candle_core::Result<Self> {
        let w = vb.get((out_dim, in_dim), "weight")?;
        let w = if in_major { w.t()?.contiguous()? } else { w };
        let weight = w.flatten_all()?.to_vec1::<f32>()?;
        let bias = if bias {
            Some(vb.get(out_dim, "bias")?.to_vec1::<f32>()?)
        } else {
            None
        };
        Ok(FastLinear {
            weight,
            in_major,
            bias,
            in_dim,
            out_dim,
        })
    }

    /// One layer computing several `[out, in]` layers on the same input at once (their outputs side by side),
    /// e.g. attention's query, key and value: one pass over the input instead of three.
    pub(crate) fn stacked(parts: &[FastLinear]) -> candle_core::Result<Self> {
        let first = parts
            .first()
            .ok_or_else(|| candle_core::Error::Msg("no layers to stack".into()))?;
        if parts.iter().any(|p| {
            p.in_major || p.in_dim != first.in_dim || p.bias.is_some() != first.bias.is_some()
        }) {
            candle_core::bail!(
                "stacked layers need the same input size, [out, in] weights and bias presence"
            );
        }
        Ok(FastLinear {
            weight: parts
                .iter()
                .flat_map(|p| p.weight.iter().copied())
                .collect(),
            in_major: false,
            bias: first.bias.as_ref().map(|_| {
                parts
                    .iter()
                    .flat_map(|p| p.bias.as_deref().unwrap_or(&[]).iter().copied())
                    .collect()
            }),
            in_dim: first.in_dim,
            out_dim: parts.iter().map(|p| p.out_dim).sum(),
        })
    }

    pub(crate) fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.forward_act(x, None)
    }

    /// `act(x Wᵀ + b)`, the activation fused into the bias pass.
    pub(crate) fn forward_act(
        &self,
        x: &Tensor,
        act: Option<ClipActivation>,
    ) -> candle_core::Result<Tensor> {
        use rayon::prelude::*;
        let dims = x.dims().to_vec();
        let (k, n) = (self.in_dim, self.out_dim);
        if dims.last() != Some(&k) {
            candle_core::bail!("linear layer expects {k} input features, got shape {dims:?}");
        }
        let xs = x.flatten_all()?.to_vec1::<f32>()?;
        let m = xs.len() / k;
        let mut out = vec![0f32; m * n];
        if m <= DOT_PATH_MAX_ROWS && !self.in_major {
            // out[i, o] = x[i] · W[o]: read each weight row once, all rows of x at a time.
            // Bias and activation are applied in the same task, so a layer costs one parallel pass.
            let mut out_t = vec![0f32; n * m];
            let bias = self.bias.as_deref();
            out_t
                .par_chunks_mut(m * 64)
                .enumerate()
                .for_each(|(ci, block)| {
                    for (j, dst) in block.chunks_mut(m).enumerate() {
                        let o = ci * 64 + j;
                        super::kernels::dot_rows(&xs, k, &self.weight[o * k..(o + 1) * k], dst);
                        let b = bias.map_or(0.0, |b| b[o]);
                        dst.iter_mut().for_each(|v| *v = activate(*v + b, act));
                    }
                });
            for i in 0..m {
                for o in 0..n {
                    out[i * n + o] = out_t[o * m + i];
                }
            }
        } else {
            super::kernels::sgemm(
                m,
                n,
                k,
                &xs,
                k,
                &self.weight,
                if self.in_major { n } else { 1 },
                if self.in_major { 1 } else { k },
                &mut out,
                false,
                rayon::current_num_threads(),
            );
            let zero = vec![0f32; n];
            let b = self.bias.as_deref().unwrap_or(&zero);
            out.par_chunks_mut(n).for_each(|row| {
                for (v, bv) in row.iter_mut().zip(b) {
                    *v = activate(*v + bv, act);
                }
            });
        }
        let mut shape = dims;
        *shape.last_mut().expect("non-empty shape") = n;
        Tensor::from_vec(out, shape, x.device())
    }
}

/// `act(y)`.
#[inline]
fn activate(y: f32, act: Option<ClipActivation>) -> f32 {
    match act {
        None => y,
        Some(ClipActivation::QuickGelu) => y / (1.0 + (-1.702 * y).exp()),
        Some(ClipActivation::Gelu) => 0.5 * y * (1.0 + erf(y * std::f32::consts::FRAC_1_SQRT_2)),
    }
}

/// The error function, |error| < 1.2e-7 (Numerical Recipes' Chebyshev fit of erfc), for exact-GELU models.
fn erf(x: f32) -> f32 {
    let z = x.abs() as f64;
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    let v = (1.0 - r) as f32;
    if x >= 0.0 {
        v
    } else {
        -v
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn erf_matches_known_values() {
        for (x, want) in [
            (0.0f32, 0.0f32),
            (0.5, 0.520_499_9),
            (1.0, 0.842_700_8),
            (-2.0, -0.995_322_3),
            (3.0, 0.999_977_9),
        ] {
            assert!(
                (super::erf(x) - want).abs() < 1e-6,
                "erf({x}) = {}",
                super::erf(x)
            );
        }
    }
}
