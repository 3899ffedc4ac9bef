//! Weights by name: one memory-mapped safetensors loader for every network.

use std::path::Path;

use crate::core::error::{Error, Result};

/// A memory-mapped f32 `VarBuilder` over one safetensors file (models load their tensors from it by name).
pub fn mmap_var_builder(weights: &Path) -> Result<candle_nn::VarBuilder<'static>> {
    // SAFETY: read-only memory map; lernr never writes weights files while reading them.
    unsafe {
        candle_nn::VarBuilder::from_mmaped_safetensors(
            &[weights],
            candle_core::DType::F32,
            &candle_core::Device::Cpu,
        )
    }
    .map_err(|e| Error::Weights {
        path: weights.into(),
        msg: format!("cannot read safetensors: {e}"),
    })
}
