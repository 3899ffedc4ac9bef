//! The RNR-Map decoder: a GSN-style locally conditioned radiance field read from the latent grid, volume
//! rendering of features and depth, and the RGB heads.
//!
//! * [`NerfMlp`]: the StyleGAN2-modulated MLP (`NerfStyleGenerator`: 8 × 128 modulated linear layers, coordinate
//!   skip at layer 4, density head, view-dependent 128-d feature head). The hot path is fused by hand: one SIMD
//!   GEMM per layer over chunks of samples, with modulation, demodulation and activation in the same pass.
//! * [`RenderHead`]: the large model's per-pixel MLP (128 → 64 → 3, sigmoid) or the small model's GSN
//!   `RenderNet2d` (transposed conv, blur, leaky ReLU, toRGB, sigmoid; 2× upsampling).
//! * [`march_rays`]: ray samples → bilinear latent lookup (`grid_sample`, `align_corners = False`, zero
//!   padding) → local in-cell coordinates + global y → MLP → softplus density → volume rendering.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use super::layers::{
    Blur, EqualConv2d, EqualConvTranspose2d, FusedLeakyRelu, LRELU_GAIN, LRELU_SLOPE,
};
use super::{RnrConfig, RnrVariant};

/// Demodulation / input-normalisation epsilon of `ModulationLinear`.
const MOD_EPS: f32 = 1e-8;
/// Samples per work unit of the fused MLP (a multiple of the samples per ray keeps rays whole).
const RAYS_PER_CHUNK: usize = 8;

/// Row-major `c (+)= a · B` for the decoder's single-threaded chunks (`a` rows contiguous).
#[allow(clippy::too_many_arguments)]
fn sgemm(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    b: &[f32],
    b_rs: usize,
    b_cs: usize,
    c: &mut [f32],
    accumulate: bool,
) {
    crate::kernels::sgemm(m, n, k, a, k, b, b_rs, b_cs, c, accumulate, 1)
}

/// One `ModulationLinear` layer, weights pre-scaled (and pre-demodulated) at load.
#[derive(Debug, Clone)]
struct ModLinear {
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

    /// `out[n×out] = layer(input[n×in], z[n×z_dim])`; `gamma` is scratch of `n×in`.
    fn forward(
        &self,
        n: usize,
        z: &[f32],
        z_dim: usize,
        input: &mut [f32],
        gamma: &mut [f32],
        out: &mut [f32],
    ) {
        let (ic, oc) = (self.in_ch, self.out_ch);
        let gamma = &mut gamma[..n * ic];
        for row in gamma.chunks_exact_mut(ic) {
            row.copy_from_slice(&self.mod_bias);
        }
        // gamma += z · mod_weightᵀ
        sgemm(n, ic, z_dim, z, &self.mod_weight, 1, z_dim, gamma, true);
        let input = &mut input[..n * ic];
        for (x, g) in input.chunks_exact_mut(ic).zip(gamma.chunks_exact(ic)) {
            let mut ss = 0f32;
            for (xv, gv) in x.iter_mut().zip(g) {
                *xv *= gv;
                ss += *xv * *xv;
            }
            if self.demodulate {
                let d = 1.0 / (ss + MOD_EPS).sqrt();
                x.iter_mut().for_each(|v| *v *= d);
            }
        }
        let out = &mut out[..n * oc];
        sgemm(n, oc, ic, input, &self.weight, 1, ic, out, false);
        let (slope, gain) = (LRELU_SLOPE as f32, LRELU_GAIN as f32);
        for row in out.chunks_exact_mut(oc) {
            for (v, b) in row.iter_mut().zip(&self.bias) {
                let y = *v + b;
                *v = if self.activate {
                    if y >= 0.0 {
                        y * gain
                    } else {
                        y * slope * gain
                    }
                } else {
                    y
                };
            }
        }
    }
}

/// NeRF positional encoding `[x, sin(f₀x), cos(f₀x), sin(f₁x), cos(f₁x), …]` (frequencies `2^k`, no π).
fn positional_encoding(x: &[f32; 3], freqs: &[f32], out: &mut [f32]) {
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

/// Scratch buffers of one chunk of samples.
struct MlpScratch {
    pe_coord: Vec<f32>,
    pe_dir: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    gamma: Vec<f32>,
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
    z_dim: usize,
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
    pub fn feature_dim(&self) -> usize {
        self.channels
    }

    fn scratch(&self, n: usize) -> MlpScratch {
        let pe_c = 3 + 6 * self.coord_freqs.len();
        let pe_d = 3 + 6 * self.dir_freqs.len();
        let widest = self.channels + pe_c.max(pe_d);
        MlpScratch {
            pe_coord: vec![0.0; n * pe_c],
            pe_dir: vec![0.0; n * pe_d],
            a: vec![0.0; n * widest],
            b: vec![0.0; n * widest],
            gamma: vec![0.0; n * widest],
        }
    }

    #[allow(clippy::too_many_arguments)]
    /// Runs `n` samples: latents `z [n×32]`, MLP-space coordinates `[n×3]` (local x, global y, local z) and
    /// unit view directions `[n×3]`; writes features `[n×128]` and raw density logits `[n]`.
    fn forward_into(
        &self,
        n: usize,
        z: &[f32],
        coords: &[[f32; 3]],
        dirs: &[[f32; 3]],
        s: &mut MlpScratch,
        feat: &mut [f32],
        alpha: &mut [f32],
    ) {
        let pe_c = 3 + 6 * self.coord_freqs.len();
        let pe_d = 3 + 6 * self.dir_freqs.len();
        for i in 0..n {
            positional_encoding(
                &coords[i],
                &self.coord_freqs,
                &mut s.pe_coord[i * pe_c..(i + 1) * pe_c],
            );
            positional_encoding(
                &dirs[i],
                &self.dir_freqs,
                &mut s.pe_dir[i * pe_d..(i + 1) * pe_d],
            );
        }
        let ch = self.channels;
        let zd = self.z_dim;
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
            layer.forward(n, z, zd, &mut s.a, &mut s.gamma, &mut s.b);
            std::mem::swap(&mut s.a, &mut s.b);
        }
        // Density head reads h without changing it: copy h into b as its (modulated) input.
        s.b[..n * ch].copy_from_slice(&s.a[..n * ch]);
        self.fc_alpha
            .forward(n, z, zd, &mut s.b, &mut s.gamma, &mut alpha[..n]);
        self.fc_feat
            .forward(n, z, zd, &mut s.a, &mut s.gamma, &mut s.b);
        // input = cat[h, PE(dirs)]
        let w = ch + pe_d;
        for i in 0..n {
            s.a[i * w..i * w + ch].copy_from_slice(&s.b[i * ch..(i + 1) * ch]);
            s.a[i * w + ch..(i + 1) * w].copy_from_slice(&s.pe_dir[i * pe_d..(i + 1) * pe_d]);
        }
        self.fc_viewdir
            .forward(n, z, zd, &mut s.a, &mut s.gamma, &mut s.b);
        self.fc_out.forward(n, z, zd, &mut s.b, &mut s.gamma, feat);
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
                self.forward_into(
                    m,
                    &z[start * self.z_dim..(start + m) * self.z_dim],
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

/// A latent grid laid out for lookups: `[S, S, C]` (cell-major, each cell's code contiguous).
pub struct CellLatents<'a> {
    pub size_cells: usize,
    pub channels: usize,
    pub data: &'a [f32],
    /// Half the side of the map, metres: points are normalised by it for the bilinear lookup.
    pub half_extent_m: f32,
}

/// One camera ray: origin and un-normalised direction (camera-frame z component −1, so `t` is planar depth).
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub origin: [f32; 3],
    pub direction: [f32; 3],
}

/// Per-ray results of volume rendering.
pub struct MarchOutput {
    /// `[rays × 128]` volume-rendered radiance features.
    pub features: Vec<f32>,
    /// Expected planar depth, metres.
    pub depth_m: Vec<f32>,
    /// Accumulated opacity `Σ wᵢ`.
    pub opacity: Vec<f32>,
}

/// PyTorch's `softplus` (β = 1, threshold 20).
#[inline]
fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

/// `grid_sample(bilinear, align_corners=False, zeros)` of the latent grid at normalised point `(xn, zn)`
/// (grid x ← z/half → column, grid y ← x/half → row), accumulated into `out`.
#[inline]
fn sample_latent(grid: &CellLatents, xn: f32, zn: f32, out: &mut [f32]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    let s = grid.size_cells as f32;
    let ix = ((zn + 1.0) * s - 1.0) / 2.0;
    let iy = ((xn + 1.0) * s - 1.0) / 2.0;
    let ix0 = ix.floor();
    let iy0 = iy.floor();
    let (ix1, iy1) = (ix0 + 1.0, iy0 + 1.0);
    let taps = [
        (ix0, iy0, (ix1 - ix) * (iy1 - iy)),
        (ix1, iy0, (ix - ix0) * (iy1 - iy)),
        (ix0, iy1, (ix1 - ix) * (iy - iy0)),
        (ix1, iy1, (ix - ix0) * (iy - iy0)),
    ];
    let c = grid.channels;
    for (tx, ty, w) in taps {
        if tx >= 0.0 && ty >= 0.0 && tx < s && ty < s {
            let cell = (ty as usize * grid.size_cells + tx as usize) * c;
            for (o, v) in out.iter_mut().zip(&grid.data[cell..cell + c]) {
                *o += v * w;
            }
        }
    }
}

/// GSN's local coordinate: position inside the cell in [-1, 1] (`l - round(l - 0.5)`, half-to-even).
#[inline]
fn local_coordinate(normalised: f32, cells: f32) -> f32 {
    let l = (normalised + 1.0) / 2.0 * cells;
    let l = l - (l - 0.5).round_ties_even();
    l * 2.0 - 1.0
}

/// Volume-renders `rays` through the latent grid with RNR-Map's sampling (`samples_per_ray` uniform samples
/// on `[near, far]`, deterministic), in parallel over chunks of rays.
pub fn march_rays(mlp: &NerfMlp, cfg: &RnrConfig, grid: &CellLatents, rays: &[Ray]) -> MarchOutput {
    let spr = cfg.samples_per_ray;
    let ch = mlp.feature_dim();
    let zd = mlp.z_dim;
    // torch.linspace(0, 1, n) then near·(1 − t) + far·t
    let (near, far) = (cfg.near_m as f32, cfg.far_m as f32);
    let t_vals: Vec<f32> = (0..spr)
        .map(|i| {
            let step = 1.0 / (spr - 1) as f32;
            let t = if i < spr / 2 {
                i as f32 * step
            } else {
                1.0 - (spr - 1 - i) as f32 * step
            };
            near * (1.0 - t) + far * t
        })
        .collect();
    let y_scale = cfg.trained_half_extent_m as f32;
    let cells = grid.size_cells as f32;
    let n_rays = rays.len();
    let mut features = vec![0f32; n_rays * ch];
    let mut depth_m = vec![0f32; n_rays];
    let mut opacity = vec![0f32; n_rays];
    features
        .par_chunks_mut(RAYS_PER_CHUNK * ch)
        .zip(depth_m.par_chunks_mut(RAYS_PER_CHUNK))
        .zip(opacity.par_chunks_mut(RAYS_PER_CHUNK))
        .enumerate()
        .for_each_init(
            || {
                (
                    mlp.scratch(RAYS_PER_CHUNK * spr),
                    vec![0f32; RAYS_PER_CHUNK * spr * zd],
                    vec![0f32; RAYS_PER_CHUNK * spr * ch],
                )
            },
            |(scratch, z, feat), (ci, ((f_out, d_out), o_out))| {
                let chunk_rays = &rays[ci * RAYS_PER_CHUNK..ci * RAYS_PER_CHUNK + d_out.len()];
                let n = chunk_rays.len() * spr;
                let mut coords = Vec::with_capacity(n);
                let mut dirs = Vec::with_capacity(n);
                for (ri, ray) in chunk_rays.iter().enumerate() {
                    let d = ray.direction;
                    let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    let view = [d[0] / norm, d[1] / norm, d[2] / norm];
                    for (si, &t) in t_vals.iter().enumerate() {
                        let p = [
                            ray.origin[0] + d[0] * t,
                            ray.origin[1] + d[1] * t,
                            ray.origin[2] + d[2] * t,
                        ];
                        let xn = p[0] / grid.half_extent_m;
                        let zn = p[2] / grid.half_extent_m;
                        let k = ri * spr + si;
                        sample_latent(grid, xn, zn, &mut z[k * zd..(k + 1) * zd]);
                        coords.push([
                            local_coordinate(xn, cells),
                            p[1] / y_scale,
                            local_coordinate(zn, cells),
                        ]);
                        dirs.push(view);
                    }
                }
                let mut alpha = vec![0f32; n];
                mlp.forward_into(
                    n,
                    &z[..n * zd],
                    &coords,
                    &dirs,
                    scratch,
                    &mut feat[..n * ch],
                    &mut alpha,
                );
                for (ri, ray) in chunk_rays.iter().enumerate() {
                    let d = ray.direction;
                    let dnorm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    let mut transmittance = 1f32;
                    let (mut depth, mut acc) = (0f32, 0f32);
                    let f_ray = &mut f_out[ri * ch..(ri + 1) * ch];
                    f_ray.iter_mut().for_each(|v| *v = 0.0);
                    for si in 0..spr {
                        let dist = if si + 1 < spr {
                            t_vals[si + 1] - t_vals[si]
                        } else {
                            1e10
                        } * dnorm;
                        let sigma = softplus(alpha[ri * spr + si]);
                        let a = 1.0 - (-sigma * dist).exp();
                        let w = a * transmittance;
                        transmittance *= 1.0 - a + 1e-10;
                        let k = ri * spr + si;
                        for (o, v) in f_ray.iter_mut().zip(&feat[k * ch..(k + 1) * ch]) {
                            *o += w * v;
                        }
                        depth += w * t_vals[si];
                        acc += w;
                    }
                    d_out[ri] = depth;
                    o_out[ri] = acc;
                }
            },
        );
    MarchOutput {
        features,
        depth_m,
        opacity,
    }
}

/// The large model's per-pixel render MLP: `Linear(128→64) → ReLU → Linear(64→3) → sigmoid`.
#[derive(Debug, Clone)]
pub struct RenderMlp {
    fc0: candle_nn::Linear,
    fc2: candle_nn::Linear,
}

/// The small model's `RenderNet2d` (one `ConvRenderBlock2d`, blur mode, not deep).
#[derive(Debug, Clone)]
pub struct RenderNet2d {
    conv: EqualConvTranspose2d,
    blur: Blur,
    activation: FusedLeakyRelu,
    to_rgb: EqualConv2d,
}

/// Features → RGB.
#[derive(Debug, Clone)]
pub enum RenderHead {
    Mlp(RenderMlp),
    Net2d(RenderNet2d),
}

impl RenderHead {
    /// Loads the head of the configured variant (prefix `texture_net`).
    pub fn new(vb: VarBuilder, cfg: &RnrConfig) -> candle_core::Result<Self> {
        let ch = cfg.mlp_channels;
        Ok(match cfg.variant {
            RnrVariant::Large => RenderHead::Mlp(RenderMlp {
                fc0: candle_nn::linear(ch, ch / 2, vb.pp("fc.0"))?,
                fc2: candle_nn::linear(ch / 2, 3, vb.pp("fc.2"))?,
            }),
            RnrVariant::Small => {
                let b = vb.pp("render_blocks.0");
                let out = ch / 2;
                RenderHead::Net2d(RenderNet2d {
                    conv: EqualConvTranspose2d::new(b.pp("conv"), ch, out, 3, 2)?,
                    blur: Blur::new(b.pp("blur"), 4, 1)?,
                    activation: FusedLeakyRelu::new(b.pp("activation"), out)?,
                    to_rgb: EqualConv2d::new(b.pp("toRGB"), out, 3, 3, 1, 1, true)?,
                })
            }
        })
    }

    /// RGB `[3, H', W']` in [0, 1] from features `[C, H, W]` (H' = H for the MLP, 2H for `RenderNet2d`).
    pub fn forward(&self, features_chw: &Tensor) -> candle_core::Result<Tensor> {
        match self {
            RenderHead::Mlp(m) => {
                let (c, h, w) = features_chw.dims3()?;
                let x = features_chw.reshape((c, h * w))?.t()?;
                let y = m.fc2.forward(&m.fc0.forward(&x)?.relu()?)?;
                candle_nn::ops::sigmoid(&y)?.t()?.reshape((3, h, w))
            }
            RenderHead::Net2d(r) => {
                let x = features_chw.unsqueeze(0)?;
                let x = r.blur.forward(&r.conv.forward(&x)?)?;
                let x = r.activation.forward(&x)?;
                let rgb = r.to_rgb.forward(&x)?;
                candle_nn::ops::sigmoid(&rgb)?.squeeze(0)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sgemm_matches_naive() {
        let (m, n, k) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|v| v as f32 * 0.5 - 3.0).collect();
        let w: Vec<f32> = (0..n * k).map(|v| (v as f32).sin()).collect(); // [n, k]
        let mut c = vec![1f32; m * n];
        sgemm(m, n, k, &a, &w, 1, k, &mut c, true);
        for i in 0..m {
            for j in 0..n {
                let want: f32 = 1.0 + (0..k).map(|q| a[i * k + q] * w[j * k + q]).sum::<f32>();
                assert!((c[i * n + j] - want).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn local_coordinates_and_lookup_follow_gsn() {
        // cell 64 of 128 starts at normalised 0: its centre is local 0, its edges ±1.
        assert!((local_coordinate(0.5 / 64.0, 128.0)).abs() < 1e-6);
        assert!((local_coordinate(0.25 / 64.0, 128.0) + 0.5).abs() < 1e-6);
        let data: Vec<f32> = (0..4 * 4).map(|v| v as f32).collect();
        let grid = CellLatents {
            size_cells: 4,
            channels: 1,
            data: &data,
            half_extent_m: 1.0,
        };
        let mut out = [0f32];
        // centre of cell (row 1, col 2): normalised row = (1.5/4)*2-1, col = (2.5/4)*2-1
        sample_latent(&grid, -0.25, 0.25, &mut out);
        assert!((out[0] - 6.0).abs() < 1e-6);
        // half-way between columns 2 and 3 of row 0
        sample_latent(&grid, -0.75, 0.5, &mut out);
        assert!((out[0] - 2.5).abs() < 1e-6);
        // beyond the last column: zero padding halves the value
        sample_latent(&grid, -0.75, 1.0, &mut out);
        assert!((out[0] - 1.5).abs() < 1e-6);
    }
}
