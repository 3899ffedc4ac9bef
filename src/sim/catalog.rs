//! Sweet Home 3D catalogues: furniture libraries (`PluginFurnitureCatalog.properties`) and the default texture
//! catalogue (`DefaultTexturesCatalog.properties`), read from an asset folder written by
//! `scripts/fetch-assets.sh`:
//! ```text
//! ROOT/furniture/<Library>/PluginFurnitureCatalog.properties   (+ the models it names)
//! ROOT/sweethome3d/com/eteks/sweethome3d/io/DefaultTexturesCatalog.properties (+ textures)
//! ```
//! Catalogue files are Java properties in ISO-8859-1; entries are numbered keys (`name#12=Sofa`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::sources::FurnitureSources;
pub use super::sources::ModelFormat;
use crate::core::error::{Error, Result};

/// The furniture catalogue file name inside a library folder.
pub(crate) const FURNITURE_CATALOG_FILE: &str = "PluginFurnitureCatalog.properties";
/// Where the default furniture catalogue (models in the jar) lies under `ROOT/sweethome3d`.
pub(crate) const DEFAULT_FURNITURE_CATALOG_PATH: &str =
    "com/eteks/sweethome3d/io/DefaultFurnitureCatalog.properties";
/// The library name given to the jar's default furniture.
pub(crate) const DEFAULT_LIBRARY: &str = "SweetHome3D-default";
/// Where the default texture catalogue lies under `ROOT/sweethome3d`.
pub(crate) const TEXTURES_CATALOG_PATH: &str =
    "com/eteks/sweethome3d/io/DefaultTexturesCatalog.properties";

/// One piece of furniture of a catalogue.
#[derive(Debug, Clone, Serialize)]
pub struct FurnitureEntry {
    /// Library folder name (e.g. `Scopia`).
    pub library: String,
    /// Catalogue id (e.g. `Scopia#bed1`), unique across libraries.
    pub id: String,
    pub name: String,
    pub category: String,
    pub tags: Vec<String>,
    /// Absolute path of the OBJ file.
    #[serde(skip)]
    pub model_path: PathBuf,
    /// Size in centimetres after `model_rotation`: x (width), y (height), z (depth).
    pub width_cm: f64,
    pub height_cm: f64,
    pub depth_cm: f64,
    /// Height of the model's bottom above the floor, centimetres.
    pub elevation_cm: f64,
    /// Row-major 3 × 3 rotation applied to the OBJ before scaling (Sweet Home 3D's `modelRotation`).
    pub model_rotation: Option<[f64; 9]>,
    pub door_or_window: bool,
    pub creator: String,
    pub license: String,
    /// How the model file is read (Sweet Home 3D's OBJ + MTL unless a library of
    /// [`super::sources`] says otherwise). Not written to `scene.json`.
    #[serde(skip)]
    pub format: ModelFormat,
    /// The class the library itself gives the piece (the libraries of [`super::sources`] map their pieces by
    /// hand; `None`: [`super::classes::classify`] decides by name, as for Sweet Home 3D).
    #[serde(skip)]
    pub class: Option<crate::core::labels::ObjectClass>,
}

/// One texture of the default texture catalogue.
#[derive(Debug, Clone, Serialize)]
pub struct TextureEntry {
    pub id: String,
    pub name: String,
    /// `Floor`, `Wall`, `Sky`, … as in the catalogue.
    pub category: String,
    #[serde(skip)]
    pub image_path: PathBuf,
    /// Size of one repeat of the image on a surface, centimetres.
    pub width_cm: f64,
    pub height_cm: f64,
    pub creator: String,
    pub license: String,
}

/// All furniture and textures of an asset folder.
#[derive(Debug, Clone)]
pub struct AssetLibrary {
    pub root: PathBuf,
    /// Sweet Home 3D's furniture: the models every scene draws from, split into train and held-out models.
    pub furniture: Vec<FurnitureEntry>,
    pub textures: Vec<TextureEntry>,
    /// Training-only furniture of the other libraries and the procedural generators
    /// ([`AssetLibrary::open_with`]); empty for [`AssetLibrary::open`].
    pub extra: Vec<FurnitureEntry>,
    /// What `extra` was read with.
    pub sources: FurnitureSources,
}

/// The default asset folder: `$LERNR_ASSETS`, else `${XDG_CACHE_HOME:-~/.cache}/lernr/sweethome3d`
/// (where `scripts/fetch-assets.sh` puts them).
pub fn default_assets_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("LERNR_ASSETS") {
        return PathBuf::from(dir);
    }
    let cache = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(|| PathBuf::from(".cache"));
    cache.join("lernr").join("sweethome3d")
}

/// Parses Java properties text (`key=value`, `key: value`, `#`/`!` comments, `\` line continuations,
/// `\uXXXX` and `\t`-style escapes). Later keys override earlier ones.
pub(crate) fn parse_properties(text: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut logical = String::new();
    for line in text.lines() {
        let trimmed = line.trim_start();
        if logical.is_empty()
            && (trimmed.is_empty() || trimmed.starts_with('#') || trimmed.starts_with('!'))
        {
            continue;
        }
        // An odd number of trailing backslashes continues the line.
        let trailing = trimmed.chars().rev().take_while(|c| *c == '\\').count();
        if trailing % 2 == 1 {
            logical.push_str(&trimmed[..trimmed.len() - 1]);
            continue;
        }
        logical.push_str(trimmed);
        let entry = std::mem::take(&mut logical);
        let (key, value) = split_property(&entry);
        out.insert(unescape(key), unescape(value.trim_start()));
    }
    out
}

fn split_property(line: &str) -> (&str, &str) {
    let bytes = line.as_bytes();
    let mut i = 0;
    while i < bytes.len() {
        match bytes[i] {
            b'\\' => i += 2,
            b'=' | b':' => return (line[..i].trim_end(), &line[i + 1..]),
            b' ' | b'\t' => {
                let key = &line[..i];
                let rest = line[i..].trim_start();
                let rest = rest.strip_prefix(['=', ':']).unwrap_or(rest);
                return (key, rest);
            }
            _ => i += 1,
        }
    }
    (line, "")
}

fn unescape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c != '\\' {
            out.push(c);
            continue;
        }
        match chars.next() {
            Some('t') => out.push('\t'),
            Some('n') => out.push('\n'),
            Some('r') => out.push('\r'),
            Some('f') => out.push('\u{c}'),
            Some('u') => {
                let hex: String = chars.by_ref().take(4).collect();
                match u32::from_str_radix(&hex, 16).ok().and_then(char::from_u32) {
                    Some(ch) => out.push(ch),
                    None => out.push_str(&hex),
                }
            }
            Some(other) => out.push(other),
            None => {}
        }
    }
    out
}

/// Reads a properties file as ISO-8859-1 (each byte one code point).
pub(crate) fn read_properties(path: &Path) -> Result<BTreeMap<String, String>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let text: String = bytes.iter().map(|&b| b as char).collect();
    Ok(parse_properties(&text))
}

/// Numbered entries `key#N` grouped by N (ascending).
fn numbered(props: &BTreeMap<String, String>) -> BTreeMap<u32, BTreeMap<String, String>> {
    let mut out: BTreeMap<u32, BTreeMap<String, String>> = BTreeMap::new();
    for (key, value) in props {
        if let Some((field, n)) = key.rsplit_once('#') {
            if let Ok(n) = n.parse::<u32>() {
                out.entry(n)
                    .or_default()
                    .insert(field.to_string(), value.clone());
            }
        }
    }
    out
}

fn catalog_error(path: &Path, msg: impl Into<String>) -> Error {
    Error::Assets {
        path: path.to_path_buf(),
        msg: msg.into(),
    }
}

fn number(path: &Path, fields: &BTreeMap<String, String>, key: &str, n: u32) -> Result<f64> {
    let text = fields
        .get(key)
        .ok_or_else(|| catalog_error(path, format!("entry #{n} has no {key}")))?;
    text.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| catalog_error(path, format!("entry #{n}: {key}={text:?} is not a number")))
}

/// Joins a catalogue path (`/scopia/bed1/bed1.obj`) to a folder.
fn catalogue_path(dir: &Path, value: &str) -> PathBuf {
    dir.join(value.trim().trim_start_matches('/'))
}

/// Reads one furniture library folder (its `PluginFurnitureCatalog.properties`).
pub(crate) fn read_furniture_library(dir: &Path) -> Result<Vec<FurnitureEntry>> {
    let library = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    read_furniture_catalog(&dir.join(FURNITURE_CATALOG_FILE), dir, &library)
}

/// Reads a furniture catalogue file whose model paths are relative to `model_root`.
pub(crate) fn read_furniture_catalog(
    path: &Path,
    model_root: &Path,
    library: &str,
) -> Result<Vec<FurnitureEntry>> {
    let dir = model_root;
    let props = read_properties(path)?;
    let path = path.to_path_buf();
    let library = library.to_string();
    let library_license = props.get("license").cloned().unwrap_or_default();
    let mut out = Vec::new();
    for (n, fields) in numbered(&props) {
        let (Some(id), Some(name), Some(model)) =
            (fields.get("id"), fields.get("name"), fields.get("model"))
        else {
            continue;
        };
        let model_rotation = match fields.get("modelRotation") {
            None => None,
            Some(text) => {
                let values: Vec<f64> = text
                    .split_whitespace()
                    .filter_map(|v| v.parse().ok())
                    .collect();
                let m: [f64; 9] = values.try_into().map_err(|_| {
                    catalog_error(
                        &path,
                        format!("entry #{n}: modelRotation={text:?} is not 9 numbers"),
                    )
                })?;
                Some(m)
            }
        };
        let elevation_cm = match fields.get("elevation") {
            Some(_) => number(&path, &fields, "elevation", n)?,
            None => 0.0,
        };
        let entry = FurnitureEntry {
            library: library.clone(),
            id: id.clone(),
            name: name.trim().to_string(),
            category: fields.get("category").cloned().unwrap_or_default(),
            tags: fields
                .get("tags")
                .map(|t| {
                    t.split(',')
                        .map(|s| s.trim().to_string())
                        .filter(|s| !s.is_empty())
                        .collect()
                })
                .unwrap_or_default(),
            model_path: catalogue_path(dir, model),
            width_cm: number(&path, &fields, "width", n)?,
            height_cm: number(&path, &fields, "height", n)?,
            depth_cm: number(&path, &fields, "depth", n)?,
            elevation_cm,
            model_rotation,
            door_or_window: fields
                .get("doorOrWindow")
                .is_some_and(|v| v.trim() == "true"),
            creator: fields.get("creator").cloned().unwrap_or_default(),
            license: fields
                .get("license")
                .cloned()
                .unwrap_or_else(|| library_license.clone()),
            format: ModelFormat::SweetHome3d,
            class: None,
        };
        if entry.width_cm <= 0.0 || entry.height_cm <= 0.0 || entry.depth_cm <= 0.0 {
            return Err(catalog_error(
                &path,
                format!("entry #{n} ({}) has a non-positive size", entry.id),
            ));
        }
        out.push(entry);
    }
    Ok(out)
}

/// Reads the default texture catalogue under `jar_root`.
pub(crate) fn read_texture_catalog(jar_root: &Path) -> Result<Vec<TextureEntry>> {
    let path = jar_root.join(TEXTURES_CATALOG_PATH);
    let props = read_properties(&path)?;
    let license = props.get("license").cloned().unwrap_or_default();
    let mut out = Vec::new();
    for (n, fields) in numbered(&props) {
        let (Some(id), Some(image)) = (fields.get("id"), fields.get("image")) else {
            continue;
        };
        out.push(TextureEntry {
            id: id.clone(),
            name: fields.get("name").cloned().unwrap_or_default(),
            category: fields.get("category").cloned().unwrap_or_default(),
            image_path: catalogue_path(jar_root, image),
            width_cm: number(&path, &fields, "width", n)?,
            height_cm: number(&path, &fields, "height", n)?,
            creator: fields.get("creator").cloned().unwrap_or_default(),
            license: license.clone(),
        });
    }
    Ok(out)
}

impl AssetLibrary {
    /// Opens an asset folder (see the module docs for its layout). Libraries are read in name order.
    pub fn open(root: impl AsRef<Path>) -> Result<Self> {
        Self::open_with(root, &FurnitureSources::default())
    }

    /// Opens an asset folder with the training-only furniture `sources` too (read from `ROOT/extra/`, where
    /// `scripts/fetch-furniture.sh` puts them, and generated).
    pub fn open_with(root: impl AsRef<Path>, sources: &FurnitureSources) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let furniture_dir = root.join("furniture");
        let read_dir = std::fs::read_dir(&furniture_dir).map_err(|e| {
            catalog_error(
                &furniture_dir,
                format!(
                    "cannot list furniture libraries ({e}); run scripts/fetch-assets.sh {}",
                    root.display()
                ),
            )
        })?;
        let mut dirs: Vec<PathBuf> = read_dir
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join(FURNITURE_CATALOG_FILE).is_file())
            .collect();
        dirs.sort();
        if dirs.is_empty() {
            return Err(catalog_error(
                &furniture_dir,
                format!("no library with a {FURNITURE_CATALOG_FILE}; run scripts/fetch-assets.sh"),
            ));
        }
        let mut furniture = Vec::new();
        for dir in &dirs {
            furniture.extend(read_furniture_library(dir)?);
        }
        let jar_root = root.join("sweethome3d");
        let default_catalog = jar_root.join(DEFAULT_FURNITURE_CATALOG_PATH);
        if default_catalog.is_file() {
            furniture.extend(read_furniture_catalog(
                &default_catalog,
                &jar_root,
                DEFAULT_LIBRARY,
            )?);
        }
        let textures = read_texture_catalog(&jar_root)?;
        let mut library = Self {
            root,
            furniture,
            textures,
            extra: Vec::new(),
            sources: sources.clone(),
        };
        library.extra = super::sources::read_sources(&library, sources)?;
        Ok(library)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn properties_escapes_and_continuations() {
        let p =
            parse_properties("# c\nname#1=Caf\\u00e9 \\\n  table\nwidth#1 : 80\n! x\nkey\\=a=b\n");
        assert_eq!(p["name#1"], "Café table");
        assert_eq!(p["width#1"], "80");
        assert_eq!(p["key=a"], "b");
    }
}
