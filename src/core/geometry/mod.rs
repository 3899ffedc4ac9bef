//! Cameras, poses and the top-down grid.
//!
//! Conventions (Habitat / OpenGL, as RNR-Map): camera axes x right, y up, looking along -z; world y is up.
//! Poses are 4 × 4 `camera_to_world` (or `camera_to_map`) rigid transforms in metres.

pub mod camera;
pub mod floor;
pub mod grid;
pub mod pose;

pub use camera::Intrinsics;
pub use grid::GridSpec;
pub use pose::{map_frame_from_first_camera, map_frame_with_up, Pose};
