//! Hand-fused CPU kernels for the hot paths: strided SGEMM (the `gemm` crate candle itself uses), shifted-GEMM
//! convolutions and separable blurs on planar `[C, H, W]` f32 buffers, and the fused linear layer ([`linear`]).

mod conv;
mod matmul;
mod planar;
mod simd;
#[cfg(test)]
mod tests;

pub use conv::*;
pub use matmul::*;
pub use planar::*;
pub use simd::*;

pub mod linear;
