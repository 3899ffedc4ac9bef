//! UFO: Alien Invasion's household objects (Debian `ufoai-data`, `base/0models.pk3`; each file GPL-2+ or
//! CC-BY-3.0 as `/usr/share/doc/ufoai-data/copyright` lists, kept as `COPYRIGHT` beside them): Quake-2 MD2
//! models ([`super::md2`]) with PNG or JPEG skins in the same folder.
//!
//! The game's models do not share one scale (a toilet is 24 units tall, a chair 40), so each piece of
//! [`PIECES`] is given a real height and scaled uniformly to it; width and depth follow from its proportions.
//! The skin is the image named by the model's first skin (`.chair` → `chair.png` or `chair.jpg`), else the
//! image of the model's own name, else grey.

use std::path::{Path, PathBuf};

use super::{mesh_size_cm, model_error, ModelFormat};
use crate::core::error::Result;
use crate::core::labels::ObjectClass;
use crate::sim::catalog::FurnitureEntry;
use crate::sim::mesh::TextureCache;

pub const CREATOR: &str = "UFO: Alien Invasion team (ufoai-data)";
/// The licence the package's copyright file gives most of these files; the per-file list is in `COPYRIGHT`.
pub const LICENSE: &str = "GPL-2+ or CC-BY-3.0 (per file: extra/ufoai/COPYRIGHT)";

/// The pieces lernr uses: path under `models/objects/`, class, the real height given to it (centimetres), and
/// the quarter turns about +y that make it face +z (most face Quake's forward axis already; the toilet's bowl
/// points sideways). The bunk bed (`bed.md2`) is left out, as Sweet Home 3D's bunk beds are.
pub const PIECES: &[(&str, ObjectClass, f64, u8)] = &[
    ("bathroom/toilet.md2", ObjectClass::Toilet, 78.0, 3),
    ("furniture/bed/bed1.md2", ObjectClass::Bed, 70.0, 0),
    ("furniture/chairs/chair.md2", ObjectClass::Chair, 85.0, 0),
    ("furniture/chairs/chair1.md2", ObjectClass::Chair, 90.0, 0),
    ("furniture/chairs/chair2.md2", ObjectClass::Chair, 90.0, 0),
    ("furniture/chairs/chair3.md2", ObjectClass::Chair, 90.0, 0),
    ("furniture/desk/desk.md2", ObjectClass::Desk, 76.0, 0),
    (
        "furniture/desklamp/desklamp.md2",
        ObjectClass::Lamp,
        45.0,
        0,
    ),
    ("furniture/dishes/cup.md2", ObjectClass::Cup, 10.0, 0),
    (
        "furniture/flowerpot2/flowerpot2.md2",
        ObjectClass::PottedPlant,
        60.0,
        0,
    ),
    ("vegi/ficus/ficus.md2", ObjectClass::PottedPlant, 120.0, 0),
    (
        "vegi/palm_plant/palm_plant.md2",
        ObjectClass::PottedPlant,
        140.0,
        0,
    ),
];

/// Reads the pieces of [`PIECES`] under `DIR/models/objects/`.
pub fn read_library(dir: &Path) -> Result<Vec<FurnitureEntry>> {
    let objects = dir.join("models").join("objects");
    let mut out = Vec::new();
    for &(rel, class, height_cm, quarters) in PIECES {
        let path = objects.join(rel);
        let bytes = std::fs::read(&path).map_err(|e| crate::core::error::Error::io(&path, e))?;
        let md2 = super::md2::parse(&path, &bytes)?;
        let skin = find_skin(&path, md2.skins.first().map(String::as_str));
        let mut mesh = super::md2::load_mesh(&path, None, &mut TextureCache::default())?;
        let rotation = (quarters != 0).then(|| super::quarter_turns(quarters));
        if let Some(r) = &rotation {
            super::rotate(&mut mesh, r);
        }
        let size = mesh_size_cm(&path, &mesh)?;
        let scale = height_cm / size[1];
        let stem = rel.trim_end_matches(".md2");
        let name = Path::new(stem)
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| stem.to_string());
        if !scale.is_finite() {
            return Err(model_error(&path, "the model has no height"));
        }
        out.push(
            super::Piece {
                library: "ufoai",
                id: format!("ufoai#{stem}"),
                name,
                category: String::new(),
                class,
                model_path: path,
                format: ModelFormat::Md2 { skin },
                size_cm: [size[0] * scale, height_cm, size[2] * scale],
                model_rotation: rotation,
                creator: CREATOR,
                license: LICENSE.into(),
            }
            .entry(),
        );
    }
    Ok(out)
}

/// The skin image of a model: its first skin name's file in the model's folder (`.png`, `.jpg`, `.tga`
/// tried), else one named like the model; `None` when neither exists.
fn find_skin(model: &Path, skin: Option<&str>) -> Option<PathBuf> {
    let dir = model.parent()?;
    let own = model.file_stem()?.to_string_lossy().into_owned();
    let mut stems = Vec::new();
    if let Some(s) = skin {
        let s = s.trim().trim_start_matches('.');
        let s = Path::new(s)
            .file_stem()
            .map(|f| f.to_string_lossy().into_owned());
        stems.extend(s);
    }
    stems.push(own);
    stems.into_iter().find_map(|stem| {
        ["png", "jpg", "tga"]
            .iter()
            .map(|ext| dir.join(format!("{stem}.{ext}")))
            .find(|p| p.is_file())
    })
}
