//! Fusion of RGB-D frames into the latent grid (RNR-Map's `calculate_mask_func` + `embed_obs`).
//!
//! Each frame is encoded to `L × L` unit-norm pixel latents (L = 64 for the large model); every latent pixel
//! is back-projected with the frame's depth (resized to `L × L` as RNR-Map does) and pose, and lands in the
//! cell under it. A cell holds the mean of every pixel latent that ever fell into it: per frame the cell mean,
//! merged with the count-weighted running mean `w ← (w_frame·n + w·N)/(N + n)`, exactly as `embed_obs` one
//! frame at a time. Unlike the original, pixels without a depth reading and points outside the grid are
//! skipped (the original piles them onto the camera cell and the border).
//!
//! Navigation statistics come from the full-resolution depth: per cell the number of points, the number at
//! floor level, the number between floor and robot height (obstacles), and min/max height.

mod builder;
mod map;
mod merge;
#[cfg(test)]
mod tests;

pub use builder::*;
pub use map::*;
pub use merge::*;
