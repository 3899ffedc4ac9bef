//! Networks, reimplemented in candle (and fused by hand where it pays), loaded by name from safetensors or
//! from the authors' PyTorch checkpoints. No model knows about maps, queries or the simulator.

pub mod clip;
pub mod efficientnet_lite;
pub mod household;
pub mod llm;
pub mod locator;
pub mod minilm;
pub mod rnr;
pub mod weights;

pub use rnr::checkpoint::WeightsInfo;
pub use rnr::{RnrConfig, RnrModel, RnrVariant};
