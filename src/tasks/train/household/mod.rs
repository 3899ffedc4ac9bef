//! Trains `HouseholdImageTower` on simulated `train`-split frames against frozen all-MiniLM-L6-v2 text
//! embeddings, and evaluates it on `eval`-split scenes.
//!
//! Losses: per patch, cross-entropy of `τ · cos(patch, label)` over the label vocabulary (object classes and
//! surfaces, [`crate::sim::dataset::label_vocabulary`]), on labelled patches; per object crop (resized to the
//! input size), cross-entropy of `τ · cos(global, class)` over the object classes (with
//! [`TrainConfig::crop_patches`] the crop's object patches also count in the patch loss). Augmentation: horizontal
//! flips (labels flipped too), for half of the images RNR-render-like degradation (down to 64 px and back), and
//! for crops (with [`TrainConfig::background_swap`]) the background outside the object's mask replaced by
//! another training frame; with [`DataConfig::recolour_prob`] furniture is rendered in other colours, with
//! [`DataConfig::furniture_stretch`] in other proportions.

mod data;
mod evaluate;
mod heads;
mod scratch;
#[cfg(test)]
mod tests;
mod tuned;

pub use data::*;
pub use evaluate::*;
pub use heads::*;
pub use scratch::*;
pub use tuned::*;
