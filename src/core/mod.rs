//! The bottom layer: errors, file helpers, the seeded rng, geometry, images and drawing, the trajectory format.

pub mod cpu;
pub mod datasets;
pub mod draw;
pub mod error;
pub mod fsutil;
pub mod geometry;
pub mod grid_search;
pub mod image;
pub mod labels;
pub mod panic_guard;
pub mod profile;
pub mod rng;
pub mod text;
pub mod trajectory;
pub mod up;
