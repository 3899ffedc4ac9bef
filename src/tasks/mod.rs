//! Pipelines that return data: go (path previews), eval (the paper's Table 1), training (cargo feature `train`).

pub mod ask;
pub mod eval;
pub mod go;
#[cfg(feature = "train")]
pub mod train;
