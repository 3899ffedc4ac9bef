//! Networks, reimplemented in candle (and fused by hand where it pays), loaded by name from safetensors or
//! from the authors' PyTorch checkpoints.

pub mod checkpoint;
pub mod clip;
pub mod clip_io;
pub mod efficientnet_lite;
pub mod household_vl;
pub mod kernels;
pub mod layers;
pub mod linear;
pub mod llm;
pub mod minilm;
pub mod rnr;
pub mod rnr_decoder;
pub mod rnr_encoder;
pub mod vl;

pub use checkpoint::WeightsInfo;
pub use rnr::{RnrConfig, RnrModel, RnrVariant};
