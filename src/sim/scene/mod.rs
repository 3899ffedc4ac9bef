//! Runs a simulation end to end and writes its files: the `lernr-trajectory/1` folder (RGB, depth and
//! instance PNGs), `scene.json` (ground truth) and `scene.png` (top-down picture).

mod config;
mod files;
mod pictures;

pub use config::*;
pub use files::*;
pub(crate) use pictures::*;
