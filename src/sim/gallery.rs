//! Contact sheets of furniture models: each model alone on a grey floor, seen from a three-quarter front view
//! above, labelled with its class and library — to look at a library's pieces (orientation, size, textures)
//! the way the simulator places them (`lernr classes --gallery OUT.png`).

use std::sync::Arc;

use image::RgbImage;

use crate::core::error::Result;
use crate::core::geometry::pose::look_pose;
use crate::core::geometry::Intrinsics;

use super::classes::ClassModel;
use super::mesh::{load_furniture_mesh, Material, Mesh, TextureCache};
use super::raster::{render, Instance, World, ID_FLOOR};

/// Side of one gallery tile, pixels (`lernr classes --gallery`'s default).
pub const TILE_PX: u32 = 160;
const FLOOR_COLOUR: [f32; 3] = [0.55, 0.55, 0.55];
const BACKGROUND: [u8; 3] = [235, 235, 240];

/// Renders one model at yaw 0 (its front towards the camera's side), from the front-right and above at a
/// distance that fits its size.
pub fn model_view(
    model: &ClassModel,
    textures: &mut TextureCache,
    side_px: u32,
) -> Result<RgbImage> {
    let mesh = load_furniture_mesh(&model.entry, textures)?;
    let (lo, hi) = mesh.bounds();
    let size = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let radius = (size[0].powi(2) + size[1].powi(2) + size[2].powi(2)).sqrt() as f64 / 2.0;
    let mut floor = Mesh::default();
    floor.materials.push(Material::colour(FLOOR_COLOUR));
    let f = (radius * 4.0 + 1.0) as f32;
    floor.push_quad(
        [[-f, 0.0, -f], [-f, 0.0, f], [f, 0.0, f], [f, 0.0, -f]],
        [[0.0; 2]; 4],
        0,
    );
    let world = World {
        instances: vec![
            Instance::new(ID_FLOOR, Arc::new(floor), 0.0, [0.0; 3]),
            Instance::new(
                1,
                Arc::new(mesh),
                0.0,
                [0.0, model.entry.elevation_cm / 100.0, 0.0],
            ),
        ],
    };
    // From front-right (+x, +z) and above, looking at the centre.
    let yaw = 35f64.to_radians();
    let pitch = -25f64.to_radians();
    let distance = radius * 2.6 + 0.15;
    let centre_y = size[1] as f64 / 2.0 + model.entry.elevation_cm / 100.0;
    let (x, z) = (
        distance * pitch.cos() * yaw.sin(),
        distance * pitch.cos() * yaw.cos(),
    );
    let y = centre_y - distance * pitch.sin();
    let pose = look_pose(x, y, z, yaw, pitch);
    let side = side_px as f64;
    let intrinsics = Intrinsics {
        width: side_px,
        height: side_px,
        fx: side / 2.0 / (25f64.to_radians()).tan(),
        fy: side / 2.0 / (25f64.to_radians()).tan(),
        cx: side / 2.0,
        cy: side / 2.0,
    };
    let frame = render(&world, &pose, &intrinsics, (distance * 4.0) as f32);
    Ok(RgbImage::from_fn(side_px, side_px, |px, py| {
        let i = py as usize * frame.width + px as usize;
        if frame.depth_m[i] == 0.0 {
            return image::Rgb(BACKGROUND);
        }
        let c = frame.rgb[i];
        image::Rgb(c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
    }))
}

/// A contact sheet of `models`, `cols` per row, tiles `tile_px` square, each labelled with its class and
/// library (models that fail to load are an error naming the file). `progress` is called after each model.
pub fn model_sheet(
    models: &[&ClassModel],
    cols: usize,
    tile_px: u32,
    progress: &dyn Fn(usize),
) -> Result<RgbImage> {
    let mut textures = TextureCache::default();
    let mut tiles = Vec::with_capacity(models.len());
    for (i, m) in models.iter().enumerate() {
        let mut tile = model_view(m, &mut textures, tile_px)?;
        crate::core::draw::draw_text(
            &mut tile,
            3,
            3,
            &m.class.name().replace('_', " "),
            1,
            [20, 20, 120],
        );
        crate::core::draw::draw_text(
            &mut tile,
            3,
            tile_px as i64 - 11,
            &m.entry.library,
            1,
            [90, 30, 30],
        );
        tiles.push(tile);
        progress(i + 1);
    }
    Ok(crate::core::draw::contact_sheet(&tiles, cols, tile_px, 2))
}
