//! Navigation on a built map: free, obstacle and unknown cells from the per-cell height statistics
//! ([`crate::map::HeightStats`]), clearance for the robot's radius, 8-connected A* and camera poses along a path.
//!
//! Conventions: cells `(row, column)` of the map grid (rows ↔ map x, columns ↔ map z, see
//! [`crate::core::geometry::GridSpec`]); positions in the map frame, metres; yaw as lernr's (the camera looks along
//! `(-sin yaw, 0, -cos yaw)`).

mod object;
mod occupancy;
mod path;
mod picture;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_occupancy;
mod views;

pub use object::*;
pub use occupancy::*;
pub use path::*;
pub(crate) use picture::*;
pub use views::*;
