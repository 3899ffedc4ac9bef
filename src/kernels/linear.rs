//! A linear layer on the project's SIMD kernels, shared by the transformer towers (CLIP, MiniLM).

use candle_core::Tensor;
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

/// Activation applied after a linear layer (CLIP's and MiniLM's MLPs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `x · σ(1.702 x)` (OpenAI CLIP).
    QuickGelu,
    /// Exact GELU.
    Gelu,
}

/// How a [`FastLinear`] keeps its weights, chosen by the model for its typical row counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum WeightLayout {
    /// `[in, out]`: the GEMM reads the rhs row by row, which packs faster (measured: ViT-B/32 batch 8,
    /// 66 → 53 ms per image).
    InMajor,
    /// `[in, out]` cut into contiguous 32-column panels ([`super::pack_column_panels`]): register
    /// tiles of 4 rows stream each panel once ([`super::few_rows_matmul`]), whatever the row count.
    /// For text towers, whose inputs are a few tokens: a short MiniLM phrase's forward pass 3.7 ms against
    /// 4.8 ms with per-output dot products over `[out, in]` rows (`cargo bench --bench minilm`, 2 cores).
    Panels,
}

/// A linear layer `y = x Wᵀ + b` on the project's SIMD kernels, over all leading dimensions at once (one large
/// product instead of one per batch element): a GEMM or weight-streaming panels, by [`WeightLayout`].
#[derive(Debug, Clone)]
pub(crate) struct FastLinear {
    /// In `layout`'s order.
    weight: Vec<f32>,
    layout: WeightLayout,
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
        layout: WeightLayout,
    ) -> candle_core::Result<Self> {
        let w = vb.get((out_dim, in_dim), "weight")?;
        let weight = match layout {
            WeightLayout::InMajor => w.t()?.contiguous()?.flatten_all()?.to_vec1::<f32>()?,
            WeightLayout::Panels => super::pack_column_panels(
                &w.t()?.contiguous()?.flatten_all()?.to_vec1::<f32>()?,
                in_dim,
                out_dim,
            ),
        };
        let bias = if bias {
            Some(vb.get(out_dim, "bias")?.to_vec1::<f32>()?)
        } else {
            None
        };
        Ok(FastLinear {
            weight,
            layout,
            bias,
            in_dim,
            out_dim,
        })
    }

    /// One layer computing several panel layers on the same input at once (their outputs side by side),
    /// e.g. attention's query, key and value: one pass over the input instead of three.
    pub(crate) fn stacked(parts: &[FastLinear]) -> candle_core::Result<Self> {
        let first = parts
            .first()
            .ok_or_else(|| candle_core::Error::Msg("no layers to stack".into()))?;
        // Panels of each part after another (only whole panels stack): one pass over the input for all parts.
        if parts.iter().any(|p| {
            p.layout != WeightLayout::Panels
                || p.in_dim != first.in_dim
                || p.bias.is_some() != first.bias.is_some()
        }) {
            candle_core::bail!(
                "stacked layers need panel weights, the same input size and bias presence"
            );
        }
        if parts[..parts.len() - 1]
            .iter()
            .any(|p| !p.out_dim.is_multiple_of(super::PANEL_COLUMNS))
        {
            candle_core::bail!(
                "stacked panel layers need output sizes that are multiples of {}",
                super::PANEL_COLUMNS
            );
        }
        let weight = parts
            .iter()
            .flat_map(|p| p.weight.iter().copied())
            .collect();
        Ok(FastLinear {
            weight,
            layout: first.layout,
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
        act: Option<Activation>,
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
        if self.layout == WeightLayout::Panels {
            // Register tiles over groups of panels; bias and activation in the same task.
            let pc = super::PANEL_COLUMNS;
            // One equal share of the panels per thread (3 tasks of 4 on 2 threads measured slower).
            let per_task = n.div_ceil(pc).div_ceil(rayon::current_num_threads()).max(1);
            let bias = self.bias.as_deref();
            let blocks: Vec<(usize, Vec<f32>)> = self
                .weight
                .par_chunks(k * pc * per_task)
                .enumerate()
                .map(|(task, panels)| {
                    let mut tiles = Vec::with_capacity(per_task * m * pc);
                    let mut tile = vec![0f32; m * pc];
                    for (j, panel) in panels.chunks_exact(k * pc).enumerate() {
                        let o0 = (task * per_task + j) * pc;
                        super::few_rows_matmul(&xs, k, panel, &mut tile);
                        for row in tile.chunks_mut(pc) {
                            for (l, v) in row.iter_mut().enumerate().take(n.saturating_sub(o0)) {
                                *v = activate(*v + bias.map_or(0.0, |b| b[o0 + l]), act);
                            }
                        }
                        tiles.extend_from_slice(&tile);
                    }
                    (task * per_task * pc, tiles)
                })
                .collect();
            for (o0, tiles) in blocks {
                for (j, tile) in tiles.chunks_exact(m * pc).enumerate() {
                    let start = o0 + j * pc;
                    let width = pc.min(n - start);
                    for i in 0..m {
                        out[i * n + start..i * n + start + width]
                            .copy_from_slice(&tile[i * pc..i * pc + width]);
                    }
                }
            }
        } else {
            super::sgemm(
                m,
                n,
                k,
                &xs,
                k,
                &self.weight,
                n,
                1,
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
pub(crate) fn activate(y: f32, act: Option<Activation>) -> f32 {
    match act {
        None => y,
        Some(Activation::QuickGelu) => y / (1.0 + super::exp_f32(-1.702 * y)),
        Some(Activation::Gelu) => 0.5 * y * (1.0 + erf(y * std::f32::consts::FRAC_1_SQRT_2)),
    }
}

/// The error function, |error| < 1.2e-7 (Numerical Recipes' Chebyshev fit of erfc), for exact-GELU models.
/// In `f32` (an `f64` exponential cost a tenth of a MiniLM phrase's time); the unit test holds it to 1e-6.
#[allow(clippy::excessive_precision)] // the published coefficients, as printed
fn erf(x: f32) -> f32 {
    let z = x.abs();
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
    let v = 1.0 - r;
    if x >= 0.0 {
        v
    } else {
        -v
    }
}

#[cfg(test)]
mod tests {
    use super::Activation;
    use super::{FastLinear, WeightLayout};
    use candle_core::{Device, Tensor};
    use candle_nn::VarBuilder;

    fn layer(out: usize, inp: usize, seed: usize, layout: WeightLayout) -> FastLinear {
        let w: Vec<f32> = (0..out * inp)
            .map(|i| (((i + seed) * 7919) % 23) as f32 / 23.0 - 0.5)
            .collect();
        let b: Vec<f32> = (0..out).map(|i| (i % 5) as f32 * 0.1 - 0.2).collect();
        let dev = Device::Cpu;
        let tensors = std::collections::HashMap::from([
            (
                "weight".to_string(),
                Tensor::from_vec(w, (out, inp), &dev).unwrap(),
            ),
            ("bias".to_string(), Tensor::from_vec(b, out, &dev).unwrap()),
        ]);
        let vb = VarBuilder::from_tensors(tensors, candle_core::DType::F32, &dev);
        FastLinear::new(vb, inp, out, true, layout).unwrap()
    }

    #[test]
    fn panels_match_the_gemm_layout_and_stack() {
        // 70 outputs: two full panels and a padded one; rows from one token to more than a register tile.
        let (inp, out) = (37, 70);
        let gemm = layer(out, inp, 1, WeightLayout::InMajor);
        let panels = layer(out, inp, 1, WeightLayout::Panels);
        for rows in [1usize, 3, 6, 9, 20] {
            let x: Vec<f32> = (0..rows * inp)
                .map(|i| ((i * 31) % 13) as f32 / 13.0 - 0.3)
                .collect();
            let x = Tensor::from_vec(x, (rows, inp), &Device::Cpu).unwrap();
            for act in [None, Some(Activation::Gelu)] {
                let run = |l: &FastLinear| -> Vec<f32> {
                    let y = l.forward_act(&x, act).unwrap();
                    y.flatten_all().unwrap().to_vec1().unwrap()
                };
                let (a, b) = (run(&gemm), run(&panels));
                assert_eq!(a.len(), rows * out);
                let diff = a
                    .iter()
                    .zip(&b)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0f32, f32::max);
                assert!(diff < 1e-5, "{rows} rows, {act:?}: {diff}");
            }
        }
        // Stacked panel layers = the parts side by side; a part with a partial panel cannot stack.
        let parts = [
            layer(64, inp, 2, WeightLayout::Panels),
            layer(32, inp, 3, WeightLayout::Panels),
        ];
        let stacked = FastLinear::stacked(&parts).unwrap();
        let x = Tensor::from_vec(
            (0..2 * inp).map(|i| i as f32 / 50.0).collect(),
            (2, inp),
            &Device::Cpu,
        )
        .unwrap();
        let joined = Tensor::cat(
            &[parts[0].forward(&x).unwrap(), parts[1].forward(&x).unwrap()],
            1,
        )
        .unwrap();
        let diff = (stacked.forward(&x).unwrap() - joined)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap();
        assert!(diff.to_scalar::<f32>().unwrap() < 1e-6);
        assert!(FastLinear::stacked(&[panels.clone(), panels]).is_err());
    }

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
