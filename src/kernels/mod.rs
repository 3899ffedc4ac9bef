//! Hand-fused CPU kernels for the hot paths: strided SGEMM (the `gemm` crate candle itself uses), shifted-GEMM
//! convolutions and separable blurs on planar `[C, H, W]` f32 buffers, and the fused linear layer ([`linear`]).

pub(crate) mod buffers;
mod conv;
mod matmul;
mod planar;
mod rows;
mod simd;
#[cfg(test)]
mod tests;
mod winograd;

pub(crate) use conv::*;
pub(crate) use matmul::*;
pub(crate) use planar::*;
pub(crate) use rows::*;
pub(crate) use simd::*;
pub(crate) use winograd::*;

pub mod linear;
