//! The image tower of lernr's household vision-language model: a small CNN mapping an RGB frame to a grid of
//! patch embeddings and a global embedding in the all-MiniLM-L6-v2 text space (384-d), so words and pictures
//! can be compared. The weights are trained by lernr on simulated frames through [`HouseholdImageTower::forward`]
//! (candle, differentiable); [`crate::vl::household::HouseholdVl`] embeds frames with the same network on the project's SIMD
//! convolution kernels (one frame per task, bias and ReLU fused), tested equal to it.
//!
//! Architecture (one source of truth: [`HouseholdVlConfig`]): five 3 × 3 convolutions, each with batch
//! normalisation and ReLU (strides 2, 2, 2, 2, 1; 128 px in → 8 × 8 patches of 16 px; at inference the batch
//! norms are folded into the convolutions), a 1 × 1 convolution to the embedding width for the patch
//! embeddings, and a linear layer on the mean of the last features (plain, or centre-weighted with
//! [`HouseholdVlConfig::centre_pooling_sigma_patches`]) for the global embedding. Input: RGB in
//! [0, 1], normalised with [`HouseholdVlConfig::pixel_mean`] / `pixel_std`.

mod fast;
pub(crate) use fast::{BackboneTaps, FastTower};
mod config;
mod files;
#[cfg(test)]
mod tests;
mod tower;

pub use config::*;
pub use files::*;
pub use tower::*;
