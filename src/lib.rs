//! # lernr — Le-RNR-Map in pure Rust
//!
//! Renderable neural radiance maps with language queries, on the CPU with candle.
//!
//! Data flows one way: frames ([`trajectory`]) → encoder ([`models`]) → map ([`map`]) → renders ([`render`]).
//! Conventions (Habitat / OpenGL, as RNR-Map): camera x right, y up, looking along -z; world y up; poses are
//! `camera_to_world` 4 × 4 rigid transforms in metres; the map frame is the first camera with pitch and roll
//! removed; grid rows ↔ x, columns ↔ z.

pub mod affordance;
pub mod error;
pub mod eval;
pub mod fsutil;
pub mod geometry;
pub mod imageops;
pub mod map;
pub mod models;
pub mod nav;
pub mod preview;
pub mod query;
pub mod render;
pub mod sim;
#[cfg(feature = "train")]
pub mod train;
pub mod trajectory;
pub mod viz;

pub use error::{Error, Result};
