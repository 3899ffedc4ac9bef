//! The Almond generated asset library (PyPI `almond-mcp` 0.6.0, CC BY 4.0): binary glTF pieces, each with an
//! `.almond.json` contract giving its measured size in millimetres. The GLBs are y up with the bottom centre at
//! the origin, in numeric millimetres, one PBR material (a base colour, no texture) per piece.
//!
//! Read with the `gltf` crate: every triangle primitive of the default scene's nodes, node transforms applied,
//! each primitive in its material's base colour (linear → sRGB); materials with an alpha under
//! one half (glass) are dropped as for Sweet Home 3D's models.

use std::path::Path;

use nalgebra::{Matrix4, Point3};
use serde::Deserialize;

use super::{linear_to_srgb, model_error, ModelFormat};
use crate::core::error::{Error, Result};
use crate::core::labels::ObjectClass;
use crate::sim::catalog::FurnitureEntry;
use crate::sim::mesh::{Material, Mesh, DEFAULT_DIFFUSE, MIN_OPACITY};

/// Creator and licence written into `scene.json` for every Almond piece (the library's own attribution).
pub const ATTRIBUTION: &str =
    "Almond generated asset library (github.com/liangjunglj-cpu/almond-mcp)";
pub const LICENSE: &str = "CC-BY-4.0";

/// The pieces lernr uses and their classes, by asset id. The rest of the library (people, trees, vehicles,
/// columns, street furniture, stools, a pendant lamp, a side table, a throw) is none of the classes.
pub const CLASSES: &[(&str, ObjectClass)] = &[
    ("gen-armchair-bent-birch-webbed-1", ObjectClass::Chair),
    ("gen-armchair-cantilever-bentwood-1", ObjectClass::Chair),
    ("gen-dining-chair-1", ObjectClass::Chair),
    ("gen-lounge-chair-bent-plywood-1", ObjectClass::Chair),
    ("gen-lounge-chair-leather-plywood-1", ObjectClass::Chair),
    ("gen-lounge-chair-molded-plywood-1", ObjectClass::Chair),
    ("gen-office-chair-1", ObjectClass::Chair),
    ("gen-side-chair-shell-wire-base-1", ObjectClass::Chair),
    ("gen-task-chair-mesh-ergonomic-1", ObjectClass::Chair),
    ("gen-sofa-2-seat-loose-cover-1", ObjectClass::Couch),
    ("gen-sofa-3-seat-1", ObjectClass::Couch),
    ("gen-bed-double-1", ObjectClass::Bed),
    ("gen-toilet-1", ObjectClass::Toilet),
    ("gen-washbasin-pedestal-1", ObjectClass::Sink),
    ("gen-refrigerator-1", ObjectClass::Refrigerator),
    ("gen-kitchen-range-1", ObjectClass::Oven),
    ("gen-dining-table-rect-1", ObjectClass::DiningTable),
    ("gen-dining-table-round-birch-1", ObjectClass::DiningTable),
    ("gen-bathtub-1", ObjectClass::Bathtub),
    ("gen-shelving-cube-2x4-1", ObjectClass::Bookshelf),
    ("gen-shelving-modular-track-1", ObjectClass::Bookshelf),
    ("gen-floor-lamp-arc-1", ObjectClass::Lamp),
    ("gen-task-lamp-balanced-arm-1", ObjectClass::Lamp),
    (
        "gen-coffee-table-freeform-glass-1",
        ObjectClass::CoffeeTable,
    ),
    ("gen-desk-1", ObjectClass::Desk),
];

/// GLB units: numeric millimetres.
const UNIT_M: f32 = 0.001;

#[derive(Deserialize)]
struct Contract {
    asset_id: String,
    name: String,
    file: String,
    dimensions_mm: Dimensions,
    #[serde(default)]
    license: Option<String>,
    #[serde(default)]
    passport: Option<Passport>,
}

#[derive(Deserialize)]
struct Dimensions {
    width: f64,
    depth: f64,
    height: f64,
}

#[derive(Deserialize)]
struct Passport {
    #[serde(default)]
    category: String,
}

/// Reads the pieces of [`CLASSES`] from `DIR/models/<id>.almond.json` (sizes, names) and their GLBs. A
/// missing or malformed contract is an error naming the file.
pub fn read_library(dir: &Path) -> Result<Vec<FurnitureEntry>> {
    let models = dir.join("models");
    let mut out = Vec::new();
    for &(id, class) in CLASSES {
        let path = models.join(format!("{id}.almond.json"));
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let contract: Contract = serde_json::from_str(&text)
            .map_err(|e| model_error(&path, format!("not an Almond asset contract: {e}")))?;
        if contract.asset_id != id {
            return Err(model_error(
                &path,
                format!(
                    "contract names asset {:?}, expected {id:?}",
                    contract.asset_id
                ),
            ));
        }
        let d = &contract.dimensions_mm;
        if [d.width, d.depth, d.height]
            .iter()
            .any(|v| !(v.is_finite() && *v > 1.0))
        {
            return Err(model_error(
                &path,
                format!(
                    "implausible dimensions {:?} mm",
                    [d.width, d.depth, d.height]
                ),
            ));
        }
        let file = Path::new(&contract.file);
        if file.components().count() != 1 || file.file_name().is_none() {
            return Err(model_error(
                &path,
                format!(
                    "the model file {:?} is not a plain file name",
                    contract.file
                ),
            ));
        }
        let passport = contract.passport.as_ref();
        out.push(
            super::Piece {
                library: "almond",
                id: format!("almond#{id}"),
                name: contract.name.clone(),
                // Sinks are matched to rooms by category (`sim::layout`): the washbasin is a bathroom's.
                category: if class == ObjectClass::Sink {
                    "bathroom".into()
                } else {
                    passport.map(|p| p.category.clone()).unwrap_or_default()
                },
                class,
                model_path: models.join(&contract.file),
                format: ModelFormat::Glb { unit_m: UNIT_M },
                size_cm: [d.width / 10.0, d.height / 10.0, d.depth / 10.0],
                model_rotation: None,
                creator: ATTRIBUTION,
                license: contract.license.clone().unwrap_or_else(|| LICENSE.into()),
            }
            .entry(),
        );
    }
    Ok(out)
}

/// Loads a binary glTF file: every triangle primitive of the default scene (or every root node), node
/// transforms applied, positions times `unit_m` (metres), one material per glTF material (its base colour;
/// textures are not read: the Almond pieces have none). A file that is not GLB, or has no opaque triangles,
/// is an error naming it.
pub fn load_glb(path: &Path, unit_m: f32) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let glb = gltf::Gltf::from_slice(&bytes)
        .map_err(|e| model_error(path, format!("not a readable glTF file: {e}")))?;
    let blob = glb.blob.as_deref();
    let document = &glb.document;
    let mut mesh = Mesh::default();
    // One lernr material per glTF material, plus a default at the end.
    let mut opaque = Vec::new();
    if document.materials().len() >= u16::MAX as usize {
        return Err(model_error(
            path,
            format!(
                "{} materials (at most {})",
                document.materials().len(),
                u16::MAX - 1
            ),
        ));
    }
    for m in document.materials() {
        let c = m.pbr_metallic_roughness().base_color_factor();
        mesh.materials.push(Material {
            diffuse: [
                linear_to_srgb(c[0]),
                linear_to_srgb(c[1]),
                linear_to_srgb(c[2]),
            ],
            texture: None,
        });
        opaque.push(c[3] >= MIN_OPACITY);
    }
    let default_material = mesh.materials.len() as u16;
    mesh.materials.push(Material::colour(DEFAULT_DIFFUSE));
    opaque.push(true);

    let roots: Vec<gltf::Node> = match document
        .default_scene()
        .or_else(|| document.scenes().next())
    {
        Some(scene) => scene.nodes().collect(),
        None => document.nodes().collect(),
    };
    let mut stack: Vec<(gltf::Node, Matrix4<f32>)> = roots
        .into_iter()
        .map(|n| (n, Matrix4::identity()))
        .collect();
    let mut visited = 0usize;
    while let Some((node, parent)) = stack.pop() {
        visited += 1;
        if visited > 100_000 {
            return Err(model_error(
                path,
                "the node hierarchy is too deep or cyclic",
            ));
        }
        let local = Matrix4::from(node.transform().matrix());
        let world = parent * local;
        if let Some(m) = node.mesh() {
            for primitive in m.primitives() {
                if primitive.mode() != gltf::mesh::Mode::Triangles {
                    continue;
                }
                let material = primitive
                    .material()
                    .index()
                    .filter(|&i| i < opaque.len() - 1)
                    .and_then(|i| u16::try_from(i).ok())
                    .unwrap_or(default_material);
                if !opaque[material as usize] {
                    continue;
                }
                append_primitive(&mut mesh, &primitive, blob, &world, unit_m, material, path)?;
            }
        }
        for child in node.children() {
            stack.push((child, world));
        }
    }
    if mesh.triangles.is_empty() {
        return Err(model_error(path, "the glTF file has no opaque triangles"));
    }
    Ok(mesh)
}

/// Most vertices or indices one primitive may claim (checked before anything is read or allocated).
const MAX_ACCESSOR_COUNT: usize = 1 << 24;

/// Checks a primitive's position and index accessors are what the reader can read without panicking or
/// allocating for a count the file does not hold: positions dense `VEC3` of `f32`, indices dense scalars of
/// `u8`, `u16` or `u32`, each backed by a buffer view and with a count in 1..=[`MAX_ACCESSOR_COUNT`].
fn check_accessors(primitive: &gltf::Primitive, path: &Path) -> Result<()> {
    use gltf::accessor::{DataType, Dimensions};
    let usable = |a: &gltf::Accessor, what: &str| -> Result<()> {
        if a.view().is_none() || a.sparse().is_some() {
            return Err(model_error(
                path,
                format!("the {what} accessor is sparse or has no buffer view"),
            ));
        }
        if !(1..=MAX_ACCESSOR_COUNT).contains(&a.count()) {
            return Err(model_error(
                path,
                format!("the {what} accessor claims {} elements", a.count()),
            ));
        }
        Ok(())
    };
    let positions = primitive
        .get(&gltf::Semantic::Positions)
        .ok_or_else(|| model_error(path, "a primitive has no positions"))?;
    if positions.dimensions() != Dimensions::Vec3 || positions.data_type() != DataType::F32 {
        return Err(model_error(path, "positions are not VEC3 floats"));
    }
    usable(&positions, "position")?;
    if let Some(indices) = primitive.indices() {
        let integer = matches!(
            indices.data_type(),
            DataType::U8 | DataType::U16 | DataType::U32
        );
        if indices.dimensions() != Dimensions::Scalar || !integer {
            return Err(model_error(
                path,
                "triangle indices are not unsigned integer scalars",
            ));
        }
        usable(&indices, "index")?;
    }
    Ok(())
}

fn append_primitive(
    mesh: &mut Mesh,
    primitive: &gltf::Primitive,
    blob: Option<&[u8]>,
    world: &Matrix4<f32>,
    unit_m: f32,
    material: u16,
    path: &Path,
) -> Result<()> {
    check_accessors(primitive, path)?;
    let reader = primitive.reader(|buffer| match buffer.source() {
        gltf::buffer::Source::Bin => blob,
        gltf::buffer::Source::Uri(_) => None,
    });
    let positions: Vec<[f32; 3]> = reader
        .read_positions()
        .ok_or_else(|| model_error(path, "a primitive has no readable positions"))?
        .collect();
    let base = mesh.positions.len() as u32;
    for p in &positions {
        let q = world.transform_point(&Point3::new(p[0], p[1], p[2]));
        if !(q.x.is_finite() && q.y.is_finite() && q.z.is_finite()) {
            return Err(model_error(path, "a vertex position is not finite"));
        }
        mesh.positions
            .push([q.x * unit_m, q.y * unit_m, q.z * unit_m]);
        mesh.uvs.push([0.0, 0.0]);
    }
    let n = positions.len() as u32;
    let indices: Vec<u32> = match reader.read_indices() {
        Some(ix) => ix.into_u32().collect(),
        None => (0..n).collect(),
    };
    // A mirroring node transform flips the winding; the rasterizer draws both sides, so it is kept as is.
    for t in indices.chunks_exact(3) {
        if t.iter().any(|&i| i >= n) {
            return Err(model_error(
                path,
                format!("a triangle index is out of range ({} vertices)", n),
            ));
        }
        mesh.triangles.push([base + t[0], base + t[1], base + t[2]]);
        mesh.triangle_material.push(material);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-triangle GLB whose index accessor has `index_type` (5123: u16) and `index_count` elements.
    fn tiny_glb(index_type: u32, index_count: u64) -> Vec<u8> {
        let mut bin = Vec::new();
        for v in [0.0f32, 0.0, 0.0, 1000.0, 0.0, 0.0, 0.0, 1000.0, 0.0] {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        for i in [0u16, 1, 2, 0] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        let json = format!(
            r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
            "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1,"material":0}}]}}],
            "materials":[{{"pbrMetallicRoughness":{{"baseColorFactor":[0.5,0.25,1.0,1.0]}}}}],
            "buffers":[{{"byteLength":{len}}}],
            "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":8}}],
            "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1000,1000,0]}},
                         {{"bufferView":1,"componentType":{index_type},"count":{index_count},"type":"SCALAR"}}]}}"#,
            len = bin.len()
        );
        let mut json = json.into_bytes();
        while json.len() % 4 != 0 {
            json.push(b' ');
        }
        let total = 12 + 8 + json.len() + 8 + bin.len();
        let mut out = Vec::new();
        out.extend_from_slice(b"glTF");
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&(total as u32).to_le_bytes());
        out.extend_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(b"JSON");
        out.extend_from_slice(&json);
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
        out
    }

    #[test]
    fn a_hand_written_glb_loads_and_bad_accessors_are_errors_not_panics() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.glb");
        std::fs::write(&path, tiny_glb(5123, 3)).unwrap();
        let mesh = load_glb(&path, UNIT_M).unwrap();
        assert_eq!(
            mesh.positions,
            vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
        );
        assert_eq!(mesh.triangles, vec![[0, 1, 2]]);
        // Base colour (0.5, 0.25, 1.0) linear → sRGB.
        let d = mesh.materials[0].diffuse;
        assert!(
            (d[0] - 0.7354).abs() < 1e-3
                && (d[1] - 0.5371).abs() < 1e-3
                && (d[2] - 1.0).abs() < 1e-6,
            "{d:?}"
        );
        // Float indices, and counts the file cannot hold: errors naming the file.
        for (kind, count) in [(5126, 3), (5123, 1_000_000_000_000), (5123, 0)] {
            std::fs::write(&path, tiny_glb(kind, count)).unwrap();
            let err = load_glb(&path, UNIT_M).unwrap_err().to_string();
            assert!(err.contains("t.glb"), "{err}");
        }
        std::fs::write(&path, b"glTF\x02\0\0\0").unwrap();
        assert!(load_glb(&path, UNIT_M)
            .unwrap_err()
            .to_string()
            .contains("t.glb"));
    }
}
