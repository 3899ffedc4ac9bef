//! The NeRF MLP of the decoder on fused buffers: modulated linear layers, positional encoding.

use candle_nn::VarBuilder;
use rayon::prelude::*;

use crate::kernels::sgemm_rows;

#[allow(unused_imports)]
use super::*;
use crate::models::rnr::layers::{LRELU_GAIN, LRELU_SLOPE};
use crate::models::rnr::RnrConfig;

/// Demodulation / input-normalisation epsilon of `ModulationLinear`.
pub(super) const MOD_EPS: f32 = 1e-8;
/// Rays per work unit of the fused MLP: in bearing order, half an image column of a 64² render, whose samples
/// share their positions (the exact render takes them a segment at a time: [`super::march`]).
pub(super) const RAYS_PER_CHUNK: usize = 32;

/// One `ModulationLinear` layer, weights pre-scaled (and pre-demodulated) at load.
#[derive(Debug, Clone)]
pub(super) struct ModLinear {
    in_ch: usize,
    out_ch: usize,
    /// `[out, in]`, times `1/sqrt(in)`, rows unit-norm when demodulated.
    weight: Vec<f32>,
    /// Modulation `EqualLinear(z_dim → in)`: `[in, z_dim]` times `1/sqrt(z_dim)`, and its bias `[in]`.
    mod_weight: Vec<f32>,
    mod_bias: Vec<f32>,
    /// Activation bias (when `activate`) or output bias.
    bias: Vec<f32>,
    demodulate: bool,
    activate: bool,
}

impl ModLinear {
    fn new(
        vb: VarBuilder,
        in_ch: usize,
        out_ch: usize,
        z_dim: usize,
        demodulate: bool,
        activate: bool,
    ) -> candle_core::Result<Self> {
        let scale = 1.0 / (in_ch as f64).sqrt();
        let mut weight = (vb.get((out_ch, in_ch), "weight")? * scale)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        if demodulate {
            for row in weight.chunks_mut(in_ch) {
                let d = 1.0 / (row.iter().map(|v| v * v).sum::<f32>() + MOD_EPS).sqrt();
                row.iter_mut().for_each(|v| *v *= d);
            }
        }
        let mvb = vb.pp("modulation");
        let mod_weight = (mvb.get((in_ch, z_dim), "weight")? * (1.0 / (z_dim as f64).sqrt()))?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let mod_bias = mvb.get(in_ch, "bias")?.to_vec1::<f32>()?;
        let bias = if activate {
            vb.pp("activate").get(out_ch, "bias")?.to_vec1::<f32>()?
        } else {
            vb.get((1, out_ch), "bias")?
                .flatten_all()?
                .to_vec1::<f32>()?
        };
        Ok(ModLinear {
            in_ch,
            out_ch,
            weight,
            mod_weight,
            mod_bias,
            bias,
            demodulate,
            activate,
        })
    }

    /// `out[n×out] = layer(input[n×in], z)` for the `n` samples of `latents`; `s` is scratch (its `gamma` left
    /// holding the modulated input).
    ///
    /// The layer is `((x ⊙ γ) · d) W + b`, `γ = z W_modᵀ + b_mod`, `d = 1/√(Σ(x ⊙ γ)² + ε)` per row when
    /// demodulating. Samples at one position share `z W_modᵀ`, computed once per position by the modulation
    /// GEMM on the positions' latents; when the batch has more positions than cells, the GEMM runs on the
    /// cells' latents instead and each sample blends its cells' rows as it modulates its input (a latent is a
    /// bilinear blend `Σₜ wₜ z_cₜ` of 4 cells', so `z W_modᵀ = Σₜ wₜ (z_cₜ W_modᵀ)`). The [`RAYS_PER_CHUNK`] rays of one
    /// bearing that [`march_rays`](super::march) batches share their sample positions (an exact render's
    /// segment: 256 samples at 8 positions). `d` is a per-row scalar, so it is applied to the GEMM's output in the bias pass
    /// instead of to its input.
    fn forward(
        &self,
        n: usize,
        latents: &BlendedLatents<'_>,
        input: &[f32],
        s: &mut LayerScratch,
        out: &mut [f32],
    ) {
        let (ic, oc) = (self.in_ch, self.out_ch);
        let z_dim = self.mod_weight.len() / ic;
        let (cells, positions) = (latents.n_cells, latents.index.len());
        grow(&mut s.gamma, n * ic);
        grow(&mut s.row_scale, n);
        // the positions' or the cells' z · mod_weightᵀ
        let by_cells = positions > cells;
        let (rows, z) = if by_cells {
            (cells, &latents.cells[..cells * z_dim])
        } else {
            (positions, &latents.blended[..positions * z_dim])
        };
        grow(&mut s.table_gamma, rows * ic);
        let table = &mut s.table_gamma[..rows * ic];
        sgemm_rows(
            rows,
            ic,
            z_dim,
            z,
            &self.mod_weight,
            1,
            z_dim,
            table,
            false,
            1,
        );
        let row = |r: u32| &table[r as usize * ic..(r as usize + 1) * ic];
        let gamma = &mut s.gamma[..n * ic];
        let input = &input[..n * ic];
        let row_scale = &mut s.row_scale[..n];
        for (((x, g), d), &p) in input
            .chunks_exact(ic)
            .zip(gamma.chunks_exact_mut(ic))
            .zip(row_scale.iter_mut())
            .zip(latents.position)
        {
            let p = p as usize;
            *d = if by_cells {
                let taps = latents.index[p].map(row);
                modulate_row_blended(x, g, &taps, &latents.weight[p], &self.mod_bias)
            } else {
                modulate_row(x, g, row(p as u32), &self.mod_bias)
            };
            if self.demodulate {
                *d = 1.0 / (*d + MOD_EPS).sqrt();
            } else {
                *d = 1.0;
            }
        }
        let out = &mut out[..n * oc];
        sgemm_rows(n, oc, ic, gamma, &self.weight, 1, ic, out, false, 1);
        let (slope, gain) = (LRELU_SLOPE as f32, LRELU_GAIN as f32);
        for (row, &d) in out.chunks_exact_mut(oc).zip(row_scale.iter()) {
            if self.activate {
                for (v, b) in row.iter_mut().zip(&self.bias) {
                    let y = *v * d + b;
                    *v = if y >= 0.0 {
                        y * gain
                    } else {
                        y * (slope * gain)
                    };
                }
            } else {
                for (v, b) in row.iter_mut().zip(&self.bias) {
                    *v = *v * d + b;
                }
            }
        }
    }
}

/// Lengthens `v` to at least `len` (zeros), never shortens it.
fn grow(v: &mut Vec<f32>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

/// `g = x ⊙ (b + Σₜ wₜ rowsₜ)` (the modulated input row, its `z W_modᵀ` blended from its cells'); returns its
/// `Σ g²`.
#[inline]
fn modulate_row_blended(
    x: &[f32],
    g: &mut [f32],
    rows: &[&[f32]; TAPS],
    w: &[f32; TAPS],
    b: &[f32],
) -> f32 {
    let n = g.len();
    let (x, b) = (&x[..n], &b[..n]);
    let [r0, r1, r2, r3] = rows.map(|r| &r[..n]);
    for j in 0..n {
        let m = w[3].mul_add(
            r3[j],
            w[2].mul_add(r2[j], w[1].mul_add(r1[j], w[0].mul_add(r0[j], b[j]))),
        );
        g[j] = x[j] * m;
    }
    crate::kernels::sum_squares(g)
}

/// `g = x ⊙ (gamma + b)` (the modulated input row, its `z W_modᵀ` given); returns its `Σ g²`.
#[inline]
fn modulate_row(x: &[f32], g: &mut [f32], gamma: &[f32], b: &[f32]) -> f32 {
    for (((gv, xv), gm), bv) in g.iter_mut().zip(x).zip(gamma).zip(b) {
        *gv = xv * (gm + bv);
    }
    crate::kernels::sum_squares(g)
}

/// Bilinear taps of a sample's latent.
pub(super) const TAPS: usize = 4;

/// The latents of a batch of samples: the distinct positions they sit at, each a blend of a few cells'
/// latents — position `p`'s latent is `Σₜ weight[p][t] · cells[index[p][t]]` (grid_sample's bilinear taps; a
/// tap off the map has weight 0), also given blended (`blended[p]`) — and each sample's position.
pub(super) struct BlendedLatents<'a> {
    /// `[n_cells × z_dim]`, row-major.
    pub cells: &'a [f32],
    pub n_cells: usize,
    /// Per position, the rows of `cells` it blends…
    pub index: &'a [[u32; TAPS]],
    /// …their weights…
    pub weight: &'a [[f32; TAPS]],
    /// …and the blend, `[positions × z_dim]`.
    pub blended: &'a [f32],
    /// Per sample, its position.
    pub position: &'a [u32],
}

/// Scratch of one modulated layer.
#[derive(Default)]
pub(super) struct LayerScratch {
    /// The positions' or the cells' `z W_modᵀ`, `[rows × in]`.
    table_gamma: Vec<f32>,
    /// The modulated input `[n × in]`.
    gamma: Vec<f32>,
    row_scale: Vec<f32>,
}

/// NeRF positional encoding `[x, sin(f₀x), cos(f₀x), sin(f₁x), cos(f₁x), …]` (frequencies `2^k`, no π).
pub(super) fn positional_encoding(x: &[f32; 3], freqs: &[f32], out: &mut [f32]) {
    out[..3].copy_from_slice(x);
    for (k, f) in freqs.iter().enumerate() {
        let base = 3 + 6 * k;
        for c in 0..3 {
            let (s, co) = (x[c] * f).sin_cos();
            out[base + c] = s;
            out[base + 3 + c] = co;
        }
    }
}

/// [`positional_encoding`] of every point of `xs` into rows of `3 + 6·freqs` (`out`), the sines and cosines of
/// all points at once ([`crate::kernels::sin_cos_into`]); `args`, `sins` and `coss` are scratch.
pub(super) fn positional_encoding_rows(
    xs: &[[f32; 3]],
    freqs: &[f32],
    out: &mut [f32],
    args: &mut Vec<f32>,
    sins: &mut Vec<f32>,
    coss: &mut Vec<f32>,
) {
    let per = 3 * freqs.len();
    let width = 3 + 2 * per;
    args.clear();
    for x in xs {
        for f in freqs {
            args.extend(x.iter().map(|v| v * f));
        }
    }
    sins.resize(args.len(), 0.0);
    coss.resize(args.len(), 0.0);
    crate::kernels::sin_cos_into(args, sins, coss);
    for (i, x) in xs.iter().enumerate() {
        let row = &mut out[i * width..(i + 1) * width];
        row[..3].copy_from_slice(x);
        for k in 0..freqs.len() {
            let (from, base) = (i * per + 3 * k, 3 + 6 * k);
            row[base..base + 3].copy_from_slice(&sins[from..from + 3]);
            row[base + 3..base + 6].copy_from_slice(&coss[from..from + 3]);
        }
    }
}

/// Scratch buffers of one chunk of samples.
pub(super) struct MlpScratch {
    pe_coord: Vec<f32>,
    pe_dir: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    layer: LayerScratch,
    /// The positional encoding's arguments, sines and cosines.
    trig_args: Vec<f32>,
    trig_sin: Vec<f32>,
    trig_cos: Vec<f32>,
}

/// The modulated NeRF MLP (`generator.local_generator.*`).
#[derive(Debug, Clone)]
pub struct NerfMlp {
    layers: Vec<ModLinear>,
    fc_alpha: ModLinear,
    fc_feat: ModLinear,
    fc_viewdir: ModLinear,
    fc_out: ModLinear,
    coord_freqs: Vec<f32>,
    dir_freqs: Vec<f32>,
    skip_layer: usize,
    pub(super) z_dim: usize,
    channels: usize,
}

impl NerfMlp {
    /// Loads the MLP (prefix `generator.local_generator`).
    pub fn new(vb: VarBuilder, cfg: &RnrConfig) -> candle_core::Result<Self> {
        let (z, ch) = (cfg.latent_dim, cfg.mlp_channels);
        let pe_coord = 3 + 6 * cfg.omega_coord;
        let pe_dir = 3 + 6 * cfg.omega_dir;
        let mut layers = Vec::with_capacity(cfg.mlp_layers);
        for i in 0..cfg.mlp_layers {
            let in_ch = if i == 0 {
                pe_coord
            } else if i == cfg.mlp_skip_layer {
                ch + pe_coord
            } else {
                ch
            };
            layers.push(ModLinear::new(
                vb.pp(format!("layers.{i}")),
                in_ch,
                ch,
                z,
                true,
                true,
            )?);
        }
        let coord_freqs = vb
            .pp("from_coords")
            .get(cfg.omega_coord, "freqs")?
            .to_vec1::<f32>()?;
        let dir_freqs = vb
            .pp("from_dirs")
            .get(cfg.omega_dir, "freqs")?
            .to_vec1::<f32>()?;
        Ok(NerfMlp {
            layers,
            fc_alpha: ModLinear::new(vb.pp("fc_alpha"), ch, 1, z, false, false)?,
            fc_feat: ModLinear::new(vb.pp("fc_feat"), ch, ch, z, true, true)?,
            fc_viewdir: ModLinear::new(vb.pp("fc_viewdir"), ch + pe_dir, ch, z, true, true)?,
            fc_out: ModLinear::new(vb.pp("fc_out"), ch, ch, z, false, false)?,
            coord_freqs,
            dir_freqs,
            skip_layer: cfg.mlp_skip_layer,
            z_dim: z,
            channels: ch,
        })
    }

    /// Feature width of the radiance field output.
    pub(crate) fn feature_dim(&self) -> usize {
        self.channels
    }

    pub(super) fn scratch(&self, n: usize) -> MlpScratch {
        let pe_c = 3 + 6 * self.coord_freqs.len();
        let pe_d = 3 + 6 * self.dir_freqs.len();
        let widest = self.channels + pe_c.max(pe_d);
        MlpScratch {
            pe_coord: vec![0.0; n * pe_c],
            pe_dir: vec![0.0; n * pe_d],
            a: vec![0.0; n * widest],
            b: vec![0.0; n * widest],
            layer: LayerScratch::default(),
            trig_args: Vec::new(),
            trig_sin: Vec::new(),
            trig_cos: Vec::new(),
        }
    }

    #[allow(clippy::too_many_arguments)]
    /// Runs `n` samples: their latents (blends of cells' latents, `z_dim` each), MLP-space coordinates `[n×3]`
    /// (local x, global y, local z) and unit view directions `[n×3]`; writes features `[n×128]` and raw density
    /// logits `[n]`.
    pub(super) fn forward_into(
        &self,
        n: usize,
        z: &BlendedLatents<'_>,
        coords: &[[f32; 3]],
        dirs: &[[f32; 3]],
        s: &mut MlpScratch,
        feat: &mut [f32],
        alpha: &mut [f32],
    ) {
        let pe_c = 3 + 6 * self.coord_freqs.len();
        let pe_d = 3 + 6 * self.dir_freqs.len();
        positional_encoding_rows(
            &coords[..n],
            &self.coord_freqs,
            &mut s.pe_coord[..n * pe_c],
            &mut s.trig_args,
            &mut s.trig_sin,
            &mut s.trig_cos,
        );
        for i in 0..n {
            // The samples of a ray share its direction: encode it once.
            if i > 0 && dirs[i] == dirs[i - 1] {
                s.pe_dir.copy_within((i - 1) * pe_d..i * pe_d, i * pe_d);
            } else {
                positional_encoding(
                    &dirs[i],
                    &self.dir_freqs,
                    &mut s.pe_dir[i * pe_d..(i + 1) * pe_d],
                );
            }
        }
        let ch = self.channels;
        // `s.a` holds the current layer input, `s.b` its output.
        s.a[..n * pe_c].copy_from_slice(&s.pe_coord[..n * pe_c]);
        for (li, layer) in self.layers.iter().enumerate() {
            if li == self.skip_layer {
                // input = cat[h, PE(coords)]
                let w = ch + pe_c;
                for i in (0..n).rev() {
                    s.a.copy_within(i * ch..(i + 1) * ch, i * w);
                }
                for i in 0..n {
                    s.a[i * w + ch..(i + 1) * w]
                        .copy_from_slice(&s.pe_coord[i * pe_c..(i + 1) * pe_c]);
                }
            }
            layer.forward(n, z, &s.a, &mut s.layer, &mut s.b);
            std::mem::swap(&mut s.a, &mut s.b);
        }
        self.fc_alpha
            .forward(n, z, &s.a, &mut s.layer, &mut alpha[..n]);
        self.fc_feat.forward(n, z, &s.a, &mut s.layer, &mut s.b);
        // input = cat[h, PE(dirs)]
        let w = ch + pe_d;
        for i in 0..n {
            s.a[i * w..i * w + ch].copy_from_slice(&s.b[i * ch..(i + 1) * ch]);
            s.a[i * w + ch..(i + 1) * w].copy_from_slice(&s.pe_dir[i * pe_d..(i + 1) * pe_d]);
        }
        self.fc_viewdir.forward(n, z, &s.a, &mut s.layer, &mut s.b);
        self.fc_out.forward(n, z, &s.b, &mut s.layer, feat);
    }

    /// Runs the MLP on arbitrary samples (a direct probe, parallel over chunks). Returns features `[n×128]`
    /// and raw density logits `[n]` (before softplus).
    pub fn forward(
        &self,
        z: &[f32],
        coords: &[[f32; 3]],
        dirs: &[[f32; 3]],
    ) -> (Vec<f32>, Vec<f32>) {
        let n = coords.len();
        let ch = self.channels;
        let chunk = 512;
        let mut feat = vec![0f32; n * ch];
        let mut alpha = vec![0f32; n];
        feat.par_chunks_mut(chunk * ch)
            .zip(alpha.par_chunks_mut(chunk))
            .enumerate()
            .for_each(|(ci, (f, a))| {
                let m = a.len();
                let start = ci * chunk;
                let mut s = self.scratch(m);
                // each sample's latent is its own cell
                let index: Vec<[u32; TAPS]> = (0..m as u32).map(|i| [i, 0, 0, 0]).collect();
                let weight = vec![[1.0, 0.0, 0.0, 0.0]; m];
                let position: Vec<u32> = (0..m as u32).collect();
                let z = &z[start * self.z_dim..(start + m) * self.z_dim];
                let latents = BlendedLatents {
                    cells: z,
                    n_cells: m,
                    index: &index,
                    weight: &weight,
                    blended: z,
                    position: &position,
                };
                self.forward_into(
                    m,
                    &latents,
                    &coords[start..start + m],
                    &dirs[start..start + m],
                    &mut s,
                    f,
                    a,
                );
            });
        (feat, alpha)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pseudo-random value in [-1, 1) from `i`.
    fn noise(i: usize) -> f32 {
        ((i as f32 * 12.9898).sin() * 43_758.547).fract()
    }

    /// The two ways to a position's modulation — the GEMM on the positions' blended latents, or on the cells'
    /// latents then blended — give the same layer output.
    #[test]
    fn modulation_by_cells_matches_modulation_by_positions() {
        let (ic, oc, z_dim, n_cells, positions, n) = (20, 12, 8, 5, 9, 14);
        let layer = ModLinear {
            in_ch: ic,
            out_ch: oc,
            weight: (0..oc * ic).map(|i| noise(i) * 0.3).collect(),
            mod_weight: (0..ic * z_dim).map(|i| noise(i + 1000) * 0.4).collect(),
            mod_bias: (0..ic).map(|i| 1.0 + noise(i + 2000) * 0.1).collect(),
            bias: (0..oc).map(|i| noise(i + 3000) * 0.2).collect(),
            demodulate: true,
            activate: true,
        };
        let cells: Vec<f32> = (0..n_cells * z_dim).map(|i| noise(i + 4000)).collect();
        let index: Vec<[u32; TAPS]> = (0..positions)
            .map(|p| std::array::from_fn(|t| ((p * 3 + t * 2) % n_cells) as u32))
            .collect();
        let weight: Vec<[f32; TAPS]> = (0..positions)
            .map(|p| std::array::from_fn(|t| 0.5 + 0.5 * noise(p * TAPS + t + 5000)))
            .collect();
        let mut blended = vec![0f32; positions * z_dim];
        for p in 0..positions {
            for t in 0..TAPS {
                let c = index[p][t] as usize;
                for k in 0..z_dim {
                    blended[p * z_dim + k] += weight[p][t] * cells[c * z_dim + k];
                }
            }
        }
        let position: Vec<u32> = (0..n).map(|i| ((i * 5) % positions) as u32).collect();
        let input: Vec<f32> = (0..n * ic).map(|i| noise(i + 6000)).collect();
        let by_cells = BlendedLatents {
            cells: &cells,
            n_cells,
            index: &index,
            weight: &weight,
            blended: &blended,
            position: &position,
        };
        assert!(positions > n_cells, "this batch takes the cells' path");
        // the same latents as positions of their own (one tap each)
        let own: Vec<[u32; TAPS]> = (0..positions as u32).map(|p| [p, 0, 0, 0]).collect();
        let one = vec![[1.0, 0.0, 0.0, 0.0]; positions];
        let by_positions = BlendedLatents {
            cells: &blended,
            n_cells: positions,
            index: &own,
            weight: &one,
            blended: &blended,
            position: &position,
        };
        let run = |latents: &BlendedLatents<'_>| {
            let mut out = vec![0f32; n * oc];
            layer.forward(n, latents, &input, &mut LayerScratch::default(), &mut out);
            out
        };
        let (a, b) = (run(&by_cells), run(&by_positions));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-5 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }
}
