//! A house simulator: seeded apartments furnished with Sweet Home 3D's artist-made furniture, a CPU
//! rasterizer for RGB / planar depth / instance ids, exploration walks written as `lernr-trajectory/1`, and
//! ground truth (`scene.json`) of every object.
//!
//! Flow: [`catalog`] (asset folder) → [`classes`] (vocabulary, splits) → [`layout`] (rooms + furniture) →
//! [`world`] (meshes) → [`walk`] (poses) → [`raster`] (frames) → [`scene`] (files).

pub mod catalog;
pub mod classes;
pub mod dataset;
pub mod gallery;
pub mod layout;
pub mod mesh;
pub mod raster;
pub mod scene;
pub mod sources;
pub mod walk;
pub mod walkable;
pub mod world;
