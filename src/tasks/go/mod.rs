//! Showing the way without moving the robot: views rendered along a path, the heading at its end that best
//! matches the query (coarse-to-fine orientation search), MaskCLIP-style saliency of the final view, and the
//! pictures and GIFs made of them.

mod heading;
mod leg;
mod pictures;
mod plan;
#[cfg(test)]
mod tests;

pub use heading::*;
pub use leg::*;
pub use pictures::*;
pub use plan::*;
