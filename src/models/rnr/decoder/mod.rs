//! The RNR-Map decoder: a GSN-style locally conditioned radiance field read from the latent grid, volume
//! rendering of features and depth, and the RGB heads.
//!
//! * [`NerfMlp`]: the StyleGAN2-modulated MLP (`NerfStyleGenerator`: 8 × 128 modulated linear layers, coordinate
//!   skip at layer 4, density head, view-dependent 128-d feature head). The hot path is fused by hand: one SIMD
//!   GEMM per layer over chunks of samples, with modulation, demodulation and activation in the same pass.
//! * [`RenderHead`]: the large model's per-pixel MLP (128 → 64 → 3, sigmoid) or the small model's GSN
//!   `RenderNet2d` (transposed conv, blur, leaky ReLU, toRGB, sigmoid; 2× upsampling).
//! * `march_rays`: ray samples → bilinear latent lookup (`grid_sample`, `align_corners = False`, zero
//!   padding) → local in-cell coordinates + global y → MLP → softplus density → volume rendering.

mod head;
mod march;
mod nerf;
#[cfg(test)]
mod tests;

pub use head::*;
pub use march::*;
pub use nerf::*;
