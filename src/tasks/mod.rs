//! Pipelines that return data and report progress through callbacks: build (a trajectory into a map), go (path
//! previews), ask (affordance search), eval (the paper's Table 1), training (cargo feature `train`). Only the
//! command line prints.

pub mod ask;
pub mod build;
pub mod eval;
pub mod go;
pub mod import;
#[cfg(feature = "train")]
pub mod train;
