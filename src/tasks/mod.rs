//! Pipelines that return data and report progress through callbacks: build (a trajectory into a map), locate (where a
//! picture was taken), go (path previews), ask (affordance search), eval (the paper's Table 1), training (cargo feature `train`). Only the
//! command line prints.

pub mod ask;
pub mod build;
pub mod eval;
#[doc(hidden)]
pub mod fuzz;
pub mod go;
pub mod import;
pub mod locate;
#[cfg(feature = "train")]
pub mod train;
