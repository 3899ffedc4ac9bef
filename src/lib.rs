//! # lernr — Le-RNR-Map in pure Rust
//!
//! Renderable neural radiance maps with language queries, on the CPU with candle.
//!
//! Data flows one way: frames ([`core::trajectory`]) → encoder ([`models`]) → map ([`map`]) → query ([`query`]) →
//! goal and path ([`planning`]) → renders ([`map::render`]). Conventions (Habitat / OpenGL, as RNR-Map): camera x
//! right, y up, looking along -z; world y up; poses are `camera_to_world` 4 × 4 rigid transforms in metres; the map
//! frame is the first camera with pitch and roll removed; grid rows ↔ x, columns ↔ z.

pub mod core;
pub mod kernels;
pub mod map;
pub mod models;
pub mod planning;
pub mod query;
pub mod sim;
pub mod tasks;
pub mod vl;

pub use self::core::error::{Error, Result};
