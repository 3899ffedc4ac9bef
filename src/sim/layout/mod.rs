//! Seeded apartment layouts: rooms along a hallway, walls with door openings, and furniture placed by room type
//! with simple rules (against walls, in corners, sofa facing a TV, chairs around a table, cups on tables), no
//! overlaps, door fronts kept clear and every room reachable.
//!
//! World frame: x east, y up, z south, metres; the floor is y = 0. A piece of furniture with yaw 0 faces +z
//! (its back toward -z), as in Sweet Home 3D's plan; yaws are quarter turns, so footprints are axis-aligned.

mod furnish;
mod generate;
mod plan;
mod types;

use furnish::*;
pub use generate::*;
use plan::*;
pub use types::*;
