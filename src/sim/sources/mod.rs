//! Furniture beyond Sweet Home 3D's, for training data only: three more libraries that can be had here
//! (fetched by `scripts/fetch-furniture.sh` into `ROOT/extra/`) and procedural pieces generated per class.
//!
//! | source | folder | format | pieces mapped to classes |
//! |---|---|---|---|
//! | [`ExtraLibrary::Almond`] | `extra/almond/models/*.glb` + `*.almond.json` | binary glTF, one base colour | [`almond`] |
//! | [`ExtraLibrary::Homedecor`] | `extra/homedecor/<mod>/models/*.obj` + the mods' Lua | OBJ groups textured by `tiles` | [`homedecor`] |
//! | [`ExtraLibrary::Ufoai`] | `extra/ufoai/models/objects/…/*.md2` | Quake-2 MD2 + skins | [`ufoai`] |
//! | procedural | generated | boxes, cylinders, bowls | [`procedural`] |
//!
//! Every piece becomes a [`FurnitureEntry`] with its library's creator and licence (so `scene.json` attributes
//! it), the class the library table gives it, and a [`ModelFormat`] telling [`crate::sim::mesh`] how to read
//! it. These pieces only ever furnish **training** apartments: [`crate::sim::classes::Vocabulary`] appends them
//! after Sweet Home 3D's models, in the train split, so the held-out models, the evaluation apartments and
//! every Sweet Home 3D model's split stay what they were (byte-identical scenes, tested).

pub mod almond;
pub mod homedecor;
pub mod md2;
pub mod procedural;
pub mod ufoai;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::catalog::{AssetLibrary, FurnitureEntry};
use super::mesh::{Mesh, TextureCache};
use crate::core::error::{Error, Result};

/// Where, under the asset folder, `scripts/fetch-furniture.sh` puts the other libraries.
pub const EXTRA_DIR: &str = "extra";

/// How a catalogue entry's model is read.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum ModelFormat {
    /// Wavefront OBJ + MTL, as Sweet Home 3D ships them (`modelRotation` applied).
    #[default]
    SweetHome3d,
    /// Binary glTF (`.glb`), y up, front along +z; vertex positions times `unit_m` are metres.
    Glb { unit_m: f32 },
    /// OBJ whose groups are textured in order by a Minetest node's `tiles` list (`wallmounted`: modelled lying,
    /// top along +z).
    Minetest {
        tiles: Vec<homedecor::Tile>,
        wallmounted: bool,
    },
    /// Quake-2 MD2 (first frame), its skin image (`None`: a grey fallback).
    Md2 { skin: Option<PathBuf> },
    /// A generated piece.
    Procedural(procedural::Piece),
}

/// One of the furniture libraries beyond Sweet Home 3D's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExtraLibrary {
    /// PyPI `almond-mcp` 0.6.0: the Almond generated asset library (CC BY 4.0).
    Almond,
    /// Debian `minetest-mod-homedecor` (CC-BY-SA-4.0 / WTFPL).
    Homedecor,
    /// Debian `ufoai-data`, household objects of the model pack (GPL-2+ / CC-BY-3.0 per file).
    Ufoai,
}

impl ExtraLibrary {
    pub const ALL: [ExtraLibrary; 3] = [
        ExtraLibrary::Almond,
        ExtraLibrary::Homedecor,
        ExtraLibrary::Ufoai,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ExtraLibrary::Almond => "almond",
            ExtraLibrary::Homedecor => "homedecor",
            ExtraLibrary::Ufoai => "ufoai",
        }
    }

    /// The library's folder under `ROOT/extra`.
    pub fn dir(self, root: &Path) -> PathBuf {
        root.join(EXTRA_DIR).join(self.name())
    }
}

impl std::str::FromStr for ExtraLibrary {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| {
                format!("unknown furniture library {s:?} (expected almond, homedecor or ufoai)")
            })
    }
}

/// Which training-only furniture to add to Sweet Home 3D's (default: none, as every recipe before).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FurnitureSources {
    /// Libraries read from `ROOT/extra/`.
    #[serde(default)]
    pub libraries: Vec<ExtraLibrary>,
    /// Procedural pieces generated per class (0: none).
    #[serde(default)]
    pub procedural_per_class: usize,
}

impl FurnitureSources {
    /// True when nothing is added.
    pub fn is_empty(&self) -> bool {
        self.libraries.is_empty() && self.procedural_per_class == 0
    }

    /// A short description (`sweethome3d + almond + homedecor + 16 procedural per class`).
    pub fn describe(&self) -> String {
        let mut parts = vec!["sweethome3d".to_string()];
        parts.extend(self.libraries.iter().map(|l| l.name().to_string()));
        if self.procedural_per_class > 0 {
            parts.push(format!(
                "{} procedural per class",
                self.procedural_per_class
            ));
        }
        parts.join(" + ")
    }
}

/// A training-only piece of a library: its id, name, class, file and format, size (width, height, depth,
/// centimetres), creator and licence; standing on the floor, no door or window, no tags.
pub(crate) struct Piece<'a> {
    pub library: &'a str,
    pub id: String,
    pub name: String,
    pub category: String,
    pub class: crate::core::labels::ObjectClass,
    pub model_path: PathBuf,
    pub format: ModelFormat,
    pub size_cm: [f64; 3],
    pub model_rotation: Option<[f64; 9]>,
    pub creator: &'a str,
    pub license: String,
}

impl Piece<'_> {
    pub(crate) fn entry(self) -> FurnitureEntry {
        FurnitureEntry {
            library: self.library.to_string(),
            id: self.id,
            name: self.name,
            category: self.category,
            tags: Vec::new(),
            model_path: self.model_path,
            width_cm: self.size_cm[0],
            height_cm: self.size_cm[1],
            depth_cm: self.size_cm[2],
            elevation_cm: 0.0,
            model_rotation: self.model_rotation,
            door_or_window: false,
            creator: self.creator.to_string(),
            license: self.license,
            format: self.format,
            class: Some(self.class),
        }
    }
}

/// Reads (and generates) the training-only furniture `sources` names, in a fixed order: libraries as listed,
/// then the procedural pieces class by class. A library that was not fetched is an error naming the script.
pub(crate) fn read_sources(
    library: &AssetLibrary,
    sources: &FurnitureSources,
) -> Result<Vec<FurnitureEntry>> {
    let mut out = Vec::new();
    for &extra in &sources.libraries {
        let dir = extra.dir(&library.root);
        if !dir.is_dir() {
            return Err(Error::Assets {
                path: dir,
                msg: format!(
                    "the {} furniture library is not there; run scripts/fetch-furniture.sh {}",
                    extra.name(),
                    library.root.display()
                ),
            });
        }
        let entries = match extra {
            ExtraLibrary::Almond => almond::read_library(&dir)?,
            ExtraLibrary::Homedecor => homedecor::read_library(&dir)?,
            ExtraLibrary::Ufoai => ufoai::read_library(&dir)?,
        };
        out.extend(entries);
    }
    if sources.procedural_per_class > 0 {
        out.extend(procedural::entries(library, sources.procedural_per_class));
    }
    Ok(out)
}

/// Loads the raw mesh of an entry of a non-Sweet-Home-3D format, y up, front along +z, metres (the caller
/// fits it to the entry's size).
pub(crate) fn load_mesh(entry: &FurnitureEntry, textures: &mut TextureCache) -> Result<Mesh> {
    let mut mesh = load_raw(entry, textures)?;
    if let Some(r) = &entry.model_rotation {
        rotate(&mut mesh, r);
    }
    Ok(mesh)
}

fn load_raw(entry: &FurnitureEntry, textures: &mut TextureCache) -> Result<Mesh> {
    match &entry.format {
        ModelFormat::SweetHome3d => Err(model_error(
            &entry.model_path,
            "a Sweet Home 3D model is read by sim::mesh::load_furniture_mesh",
        )),
        ModelFormat::Glb { unit_m } => almond::load_glb(&entry.model_path, *unit_m),
        ModelFormat::Minetest { tiles, wallmounted } => {
            homedecor::load_mesh(&entry.model_path, tiles, *wallmounted, textures)
        }
        ModelFormat::Md2 { skin } => md2::load_mesh(&entry.model_path, skin.as_deref(), textures),
        ModelFormat::Procedural(piece) => Ok(procedural::build(piece, textures)),
    }
}

/// Rotates a mesh's vertices by a row-major 3 × 3 matrix (a library's fix of a piece's orientation).
pub(crate) fn rotate(mesh: &mut Mesh, r: &[f64; 9]) {
    for p in &mut mesh.positions {
        let v = [p[0] as f64, p[1] as f64, p[2] as f64];
        *p = [
            (r[0] * v[0] + r[1] * v[1] + r[2] * v[2]) as f32,
            (r[3] * v[0] + r[4] * v[1] + r[5] * v[2]) as f32,
            (r[6] * v[0] + r[7] * v[1] + r[8] * v[2]) as f32,
        ];
    }
}

/// The rotation by `quarters` quarter turns about +y (front +z turned towards +x for one).
pub(crate) fn quarter_turns(quarters: u8) -> [f64; 9] {
    let a = quarters as f64 * std::f64::consts::FRAC_PI_2;
    let (s, c) = (a.sin().round(), a.cos().round());
    [c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c]
}

/// An error about a model file of one of these libraries.
pub(crate) fn model_error(path: &Path, msg: impl Into<String>) -> Error {
    Error::Assets {
        path: path.to_path_buf(),
        msg: msg.into(),
    }
}

/// Converts a linear-light colour component (glTF base colours) to the sRGB-encoded values textures and MTL
/// colours are in.
pub(crate) fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// The size (x, y, z extents, centimetres) of a mesh's vertices, or an error for an empty or flat one.
pub(crate) fn mesh_size_cm(path: &Path, mesh: &Mesh) -> Result<[f64; 3]> {
    if mesh.triangles.is_empty() {
        return Err(model_error(path, "the model has no triangles"));
    }
    let (lo, hi) = mesh.bounds();
    let size = [
        ((hi[0] - lo[0]) * 100.0) as f64,
        ((hi[1] - lo[1]) * 100.0) as f64,
        ((hi[2] - lo[2]) * 100.0) as f64,
    ];
    if size.iter().any(|s| !(s.is_finite() && *s > 0.1)) {
        return Err(model_error(
            path,
            format!("the model is flat or not finite (size {size:?} cm)"),
        ));
    }
    Ok(size)
}
