//! The map: fusion of frames into the latent grid, its file format, rendering views from it and pictures of it.

pub mod file;
pub mod fusion;
pub mod picture;
pub mod render;

pub use file::{load_map, save_map, MAP_FORMAT};
pub use fusion::{
    CellColours, EncoderFraming, FusionMode, HeightConfig, HeightStats, LatentMap, MapBuilder,
    VlChannels, VlMode, WorldUp,
};

use std::path::PathBuf;

/// The RNR-Map weights to render or plan on `map` with: `given`, else those recorded in the map when the file
/// is still there, else the default search ([`crate::models::rnr::find_weights`]).
pub fn weights_for_map(map: &LatentMap, given: Option<PathBuf>) -> crate::Result<PathBuf> {
    match given {
        Some(w) => Ok(w),
        None => match &map.rnr_weights {
            Some(w) if w.path.is_file() => Ok(w.path.clone()),
            _ => crate::models::rnr::find_weights(None),
        },
    }
}
