//! Turns a [`Layout`] into renderable geometry: floors, walls with door openings, the ceiling, and the
//! furniture meshes placed by their ground-truth poses.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::core::error::Result;

use super::catalog::AssetLibrary;
use super::classes::Vocabulary;
use super::layout::{Layout, SurfaceStyle};
use super::mesh::{load_furniture_mesh, Material, Mesh, TextureCache};
use super::raster::{Instance, World, ID_CEILING, ID_FLOOR, ID_WALL};

const CEILING_COLOUR: [f32; 3] = [0.86, 0.86, 0.84];

fn material_for(
    style: &SurfaceStyle,
    library: &AssetLibrary,
    cache: &mut TextureCache,
) -> Material {
    let texture = style.texture_id.as_ref().and_then(|id| {
        let entry = library.textures.iter().find(|t| &t.id == id)?;
        match cache.get(&entry.image_path) {
            Ok(t) => Some(t),
            Err(e) => {
                tracing::warn!("{e}; using a plain colour");
                None
            }
        }
    });
    Material {
        diffuse: style.colour,
        texture,
    }
}

/// Loaded furniture meshes, one per vocabulary model used.
pub(crate) type MeshCache = BTreeMap<usize, Arc<Mesh>>;

/// Builds the world of a layout. Meshes are loaded once per model (kept in `meshes` for reuse).
pub(crate) fn build_world(
    layout: &Layout,
    vocab: &Vocabulary,
    library: &AssetLibrary,
    textures: &mut TextureCache,
    meshes: &mut MeshCache,
) -> Result<World> {
    let mut instances = Vec::new();
    for (ri, room) in layout.rooms.iter().enumerate() {
        // Floor: the room plus the wall band under its walls (door thresholds are covered from both sides).
        let mut floor = Mesh::default();
        floor
            .materials
            .push(material_for(&room.floor, library, textures));
        let r = room.rect;
        let (x0, z0, x1, z1) = (
            r.min[0] as f32,
            r.min[1] as f32,
            r.max[0] as f32,
            r.max[1] as f32,
        );
        let (rx, rz) = (room.floor.repeat_m[0] as f32, room.floor.repeat_m[1] as f32);
        let uv = |x: f32, z: f32| [x / rx, -z / rz];
        floor.push_quad(
            [[x0, 0.0, z0], [x0, 0.0, z1], [x1, 0.0, z1], [x1, 0.0, z0]],
            [uv(x0, z0), uv(x0, z1), uv(x1, z1), uv(x1, z0)],
            0,
        );
        instances.push(Instance::new(ID_FLOOR, Arc::new(floor), 0.0, [0.0; 3]));

        let mut ceiling = Mesh::default();
        ceiling.materials.push(Material::colour(CEILING_COLOUR));
        let hgt = layout.wall_height_m as f32;
        ceiling.push_quad(
            [[x0, hgt, z0], [x1, hgt, z0], [x1, hgt, z1], [x0, hgt, z1]],
            [[0.0; 2]; 4],
            0,
        );
        instances.push(Instance::new(ID_CEILING, Arc::new(ceiling), 0.0, [0.0; 3]));

        let mut walls = Mesh::default();
        walls
            .materials
            .push(material_for(&room.walls, library, textures));
        let rep = [room.walls.repeat_m[0] as f32, room.walls.repeat_m[1] as f32];
        for w in layout.walls.iter().filter(|w| w.room == ri) {
            let lo = [w.min[0] as f32, w.min[1] as f32, w.min[2] as f32];
            let hi = [w.max[0] as f32, w.max[1] as f32, w.max[2] as f32];
            walls.push_box(lo, hi, rep, 0);
        }
        if !walls.triangles.is_empty() {
            instances.push(Instance::new(ID_WALL, Arc::new(walls), 0.0, [0.0; 3]));
        }
    }
    for object in &layout.objects {
        let mesh = match meshes.get(&object.model) {
            Some(m) => m.clone(),
            None => {
                let entry = &vocab.models[object.model].entry;
                let m = Arc::new(load_furniture_mesh(entry, textures)?);
                meshes.insert(object.model, m.clone());
                m
            }
        };
        instances.push(Instance::stretched(
            object.instance_id,
            mesh,
            object.stretch,
            object.yaw_rad(),
            [object.center[0], object.elevation_m, object.center[1]],
        ));
    }
    Ok(World { instances })
}
