//! The map: fusion of frames into the latent grid, and its file format.

pub mod file;
pub mod fusion;
pub mod picture;
pub mod render;

pub use file::{load_map, save_map, MAP_FORMAT};
pub use fusion::{FusionMode, LatentMap, MapBuilder, NavConfig, NavStats, VlChannels, VlMode};
