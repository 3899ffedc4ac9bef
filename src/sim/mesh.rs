//! Triangle meshes for the rasterizer: furniture loaded from OBJ/MTL with Sweet Home 3D's sizing rules, and
//! textures.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::core::error::{Error, Result};

use super::catalog::FurnitureEntry;

/// Textures are downsampled to at most this many pixels a side on load: the camera sees them at 128 × 128, so
/// bigger ones only alias and cost cache.
pub(crate) const MAX_TEXTURE_SIDE_PX: u32 = 256;
/// Materials more transparent than this (MTL `d` below it, e.g. window glass) are not drawn.
pub(crate) const MIN_OPACITY: f32 = 0.5;

/// An RGB texture, sampled with wrap-around (repeat) and bilinear filtering.
#[derive(Debug, Clone)]
pub struct Texture {
    pub width: u32,
    pub height: u32,
    /// Row-major, top row first, linear [0, 1] floats.
    pub texels: Vec<[f32; 3]>,
}

impl Texture {
    /// Loads a PNG/JPEG, downsampled to `MAX_TEXTURE_SIDE_PX`.
    pub fn load(path: &Path) -> Result<Self> {
        let img = crate::core::image::open_image(path).map_err(|e| Error::Assets {
            path: path.to_path_buf(),
            msg: format!("cannot decode texture: {e}"),
        })?;
        let mut rgb = img.to_rgb8();
        let (w, h) = rgb.dimensions();
        let scale = (MAX_TEXTURE_SIDE_PX as f64 / w.max(h) as f64).min(1.0);
        if scale < 1.0 {
            let nw = ((w as f64 * scale).round() as u32).max(1);
            let nh = ((h as f64 * scale).round() as u32).max(1);
            rgb = image::imageops::resize(&rgb, nw, nh, image::imageops::FilterType::Triangle);
        }
        Ok(Self::from_rgb8(&rgb))
    }

    pub(crate) fn from_rgb8(rgb: &image::RgbImage) -> Self {
        let texels = rgb
            .pixels()
            .map(|p| {
                [
                    p[0] as f32 / 255.0,
                    p[1] as f32 / 255.0,
                    p[2] as f32 / 255.0,
                ]
            })
            .collect();
        Self {
            width: rgb.width(),
            height: rgb.height(),
            texels,
        }
    }

    /// Mean colour (for top-down pictures).
    pub fn mean(&self) -> [f32; 3] {
        let mut acc = [0.0f64; 3];
        for t in &self.texels {
            for k in 0..3 {
                acc[k] += t[k] as f64;
            }
        }
        let n = self.texels.len().max(1) as f64;
        [
            (acc[0] / n) as f32,
            (acc[1] / n) as f32,
            (acc[2] / n) as f32,
        ]
    }

    /// Bilinear sample at OBJ texture coordinates (u right, v up; repeats outside [0, 1]).
    #[inline]
    pub(crate) fn sample(&self, u: f32, v: f32) -> [f32; 3] {
        let w = self.width as f32;
        let h = self.height as f32;
        let x = u * w - 0.5;
        let y = (1.0 - v) * h - 0.5;
        let x0 = x.floor();
        let y0 = y.floor();
        let fx = x - x0;
        let fy = y - y0;
        let wi = self.width as i64;
        let hi = self.height as i64;
        let xi = (x0 as i64).rem_euclid(wi);
        let yi = (y0 as i64).rem_euclid(hi);
        let xj = (xi + 1) % wi;
        let yj = (yi + 1) % hi;
        let at = |xx: i64, yy: i64| self.texels[(yy * wi + xx) as usize];
        let (a, b, c, d) = (at(xi, yi), at(xj, yi), at(xi, yj), at(xj, yj));
        let mut out = [0.0; 3];
        for k in 0..3 {
            let top = a[k] + (b[k] - a[k]) * fx;
            let bottom = c[k] + (d[k] - c[k]) * fx;
            out[k] = top + (bottom - top) * fy;
        }
        out
    }
}

/// A surface material: a diffuse colour, or a texture (which then replaces the colour).
#[derive(Debug, Clone)]
pub struct Material {
    pub diffuse: [f32; 3],
    pub texture: Option<Arc<Texture>>,
}

impl Material {
    pub fn colour(diffuse: [f32; 3]) -> Self {
        Self {
            diffuse,
            texture: None,
        }
    }

    /// Representative colour (texture mean or diffuse).
    pub(crate) fn mean_colour(&self) -> [f32; 3] {
        match &self.texture {
            Some(t) => t.mean(),
            None => self.diffuse,
        }
    }
}

/// An indexed triangle mesh in metres.
#[derive(Debug, Clone, Default)]
pub struct Mesh {
    pub positions: Vec<[f32; 3]>,
    /// One per position (zeros where the OBJ has none).
    pub uvs: Vec<[f32; 2]>,
    pub triangles: Vec<[u32; 3]>,
    /// Index into `materials`, one per triangle.
    pub triangle_material: Vec<u16>,
    pub materials: Vec<Material>,
}

impl Mesh {
    /// Axis-aligned bounds `(min, max)`; zeros for an empty mesh.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in &self.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if self.positions.is_empty() {
            return ([0.0; 3], [0.0; 3]);
        }
        (lo, hi)
    }

    /// Appends a quad `a b c d` (counter-clockwise seen from its front) with per-corner UVs.
    pub(crate) fn push_quad(&mut self, corners: [[f32; 3]; 4], uvs: [[f32; 2]; 4], material: u16) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&corners);
        self.uvs.extend_from_slice(&uvs);
        self.triangles.push([base, base + 1, base + 2]);
        self.triangles.push([base, base + 2, base + 3]);
        self.triangle_material
            .extend_from_slice(&[material, material]);
    }

    /// Appends an axis-aligned box `[lo, hi]` (six faces); UVs in metres divided by `uv_scale_m` along each
    /// face, so a texture repeats every `uv_scale_m` metres.
    pub fn push_box(&mut self, lo: [f32; 3], hi: [f32; 3], uv_scale_m: [f32; 2], material: u16) {
        let [x0, y0, z0] = lo;
        let [x1, y1, z1] = hi;
        let (su, sv) = (uv_scale_m[0], uv_scale_m[1]);
        let uv = |a: f32, b: f32, c: f32, d: f32| {
            [
                [a / su, b / sv],
                [c / su, b / sv],
                [c / su, d / sv],
                [a / su, d / sv],
            ]
        };
        // -z, +z, -x, +x faces (walls' sides), then bottom and top.
        self.push_quad(
            [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0]],
            uv(x0, y0, x1, y1),
            material,
        );
        self.push_quad(
            [[x1, y0, z1], [x0, y0, z1], [x0, y1, z1], [x1, y1, z1]],
            uv(x1, y0, x0, y1),
            material,
        );
        self.push_quad(
            [[x0, y0, z1], [x0, y0, z0], [x0, y1, z0], [x0, y1, z1]],
            uv(z1, y0, z0, y1),
            material,
        );
        self.push_quad(
            [[x1, y0, z0], [x1, y0, z1], [x1, y1, z1], [x1, y1, z0]],
            uv(z0, y0, z1, y1),
            material,
        );
        self.push_quad(
            [[x0, y0, z0], [x0, y0, z1], [x1, y0, z1], [x1, y0, z0]],
            uv(x0, z0, x0, z1),
            material,
        );
        self.push_quad(
            [[x0, y1, z1], [x0, y1, z0], [x1, y1, z0], [x1, y1, z1]],
            uv(x0, z1, x1, z0),
            material,
        );
    }
}

/// Loads textures once per path.
#[derive(Debug, Default)]
pub struct TextureCache {
    textures: BTreeMap<PathBuf, Arc<Texture>>,
}

impl TextureCache {
    pub fn get(&mut self, path: &Path) -> Result<Arc<Texture>> {
        if let Some(t) = self.textures.get(path) {
            return Ok(t.clone());
        }
        let t = Arc::new(Texture::load(path)?);
        self.textures.insert(path.to_path_buf(), t.clone());
        Ok(t)
    }
}

/// Resolves an MTL texture name next to the OBJ: trims stray whitespace (some Sweet Home 3D MTL lines end in
/// tabs), keeps the last word (after `-s u v`-style options) and falls back to a case-insensitive match of the
/// file name in the OBJ's folder (some name absolute paths of their author's machine).
fn resolve_texture(obj_dir: &Path, name: &str) -> Option<PathBuf> {
    let name = name.trim();
    let candidates = [name, name.split_whitespace().last().unwrap_or(name)];
    for candidate in candidates {
        let candidate = candidate.replace('\\', "/");
        let path = obj_dir.join(&candidate);
        if path.is_file() {
            return Some(path);
        }
        let file = Path::new(&candidate)
            .file_name()?
            .to_string_lossy()
            .to_lowercase();
        let parent = obj_dir;
        if let Ok(entries) = std::fs::read_dir(parent) {
            let mut matches: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name()
                        .is_some_and(|n| n.to_string_lossy().to_lowercase() == file)
                })
                .collect();
            matches.sort();
            if let Some(p) = matches.into_iter().next() {
                return Some(p);
            }
        }
    }
    None
}

/// Name standing for the built-in materials in models without an MTL file.
const BUILTIN_MTL: &str = "<java3d-default-materials>";

/// Colours for the material names of Java 3D's built-in palette that Sweet Home 3D's default models use
/// (`usemtl white`, `flltgrey`, …, with no MTL file). Approximations by name (`fl` = flat-shaded variant,
/// `dk`/`lt` darker/lighter), not Java 3D's exact values.
const BUILTIN_COLOURS: &[(&str, [f32; 3])] = &[
    ("white", [0.95, 0.95, 0.95]),
    ("flwhite", [0.95, 0.95, 0.95]),
    ("flwhite1", [0.93, 0.93, 0.93]),
    ("white.001", [0.95, 0.95, 0.95]),
    ("archwhite", [0.93, 0.92, 0.88]),
    ("archwhite2", [0.90, 0.90, 0.85]),
    ("offwhite.warm", [0.95, 0.92, 0.85]),
    ("teeth", [0.95, 0.95, 0.90]),
    ("silver", [0.75, 0.75, 0.78]),
    ("ship2", [0.60, 0.60, 0.65]),
    ("grey", [0.50, 0.50, 0.50]),
    ("flgrey", [0.50, 0.50, 0.50]),
    ("ltgrey", [0.70, 0.70, 0.70]),
    ("flltgrey", [0.70, 0.70, 0.70]),
    ("dkgrey", [0.30, 0.30, 0.30]),
    ("fldkgrey", [0.30, 0.30, 0.30]),
    ("dkdkgrey", [0.15, 0.15, 0.15]),
    ("fldkdkgrey", [0.15, 0.15, 0.15]),
    ("black", [0.05, 0.05, 0.05]),
    ("flblack", [0.05, 0.05, 0.05]),
    ("flblonde", [0.85, 0.72, 0.45]),
    ("flyellow", [0.90, 0.85, 0.30]),
    ("yellow", [0.95, 0.90, 0.20]),
    ("yellowbrt", [1.00, 0.95, 0.30]),
    ("yellow_green", [0.60, 0.80, 0.20]),
    ("amber", [0.80, 0.55, 0.10]),
    ("bone", [0.90, 0.87, 0.75]),
    ("bone2", [0.85, 0.80, 0.70]),
    ("iris", [0.35, 0.30, 0.60]),
    ("brown", [0.45, 0.28, 0.12]),
    ("flbrown", [0.45, 0.28, 0.12]),
    ("flltbrown", [0.60, 0.45, 0.30]),
    ("redwood", [0.55, 0.20, 0.12]),
    ("tan", [0.75, 0.60, 0.42]),
    ("fltan", [0.75, 0.60, 0.42]),
    ("lighttan", [0.85, 0.75, 0.60]),
    ("lighttan2", [0.85, 0.75, 0.60]),
    ("lighttannew", [0.85, 0.75, 0.60]),
    ("sand_stone", [0.80, 0.72, 0.55]),
    ("dkblue", [0.10, 0.15, 0.45]),
    ("bluteal", [0.15, 0.45, 0.50]),
    ("bluegrey", [0.45, 0.50, 0.60]),
    ("sky_blue", [0.50, 0.70, 0.95]),
    ("lavendar", [0.70, 0.60, 0.85]),
    ("red", [0.80, 0.10, 0.10]),
    ("dkred", [0.50, 0.05, 0.05]),
    ("ruby", [0.60, 0.05, 0.15]),
    ("florange", [0.95, 0.50, 0.10]),
    ("jetflame", [1.00, 0.60, 0.20]),
    ("flesh", [0.85, 0.65, 0.50]),
    ("brzskin", [0.70, 0.50, 0.35]),
    ("brownlips", [0.50, 0.30, 0.25]),
];

fn builtin_mtl() -> Vec<u8> {
    let mut text = String::new();
    for (name, c) in BUILTIN_COLOURS {
        text += &format!("newmtl {name}\nKd {} {} {}\n", c[0], c[1], c[2]);
    }
    text.into_bytes()
}

/// Grey used where a model names no material.
pub(crate) const DEFAULT_DIFFUSE: [f32; 3] = [0.75, 0.75, 0.75];

/// Loads a catalogue model the way Sweet Home 3D shows it: `modelRotation` first, then the bounding box
/// scaled to width × height × depth (cm → m), centred on x and z with its bottom at y = 0 (elevation is applied
/// at placement). Faces of nearly transparent materials are dropped; a missing or unreadable MTL or texture
/// falls back to colours (logged), a missing or empty OBJ is an error.
///
/// Models of the other libraries ([`crate::sim::sources`]) are read by their format's reader, then fitted to the
/// entry's size the same way.
pub fn load_furniture_mesh(entry: &FurnitureEntry, textures: &mut TextureCache) -> Result<Mesh> {
    if entry.format != super::sources::ModelFormat::SweetHome3d {
        let mut mesh = super::sources::load_mesh(entry, textures)?;
        if mesh.triangles.is_empty() {
            return Err(Error::Assets {
                path: entry.model_path.clone(),
                msg: format!("model {} ({}) has no triangles", entry.id, entry.name),
            });
        }
        let (lo, hi) = used_bounds(&mesh);
        fit_to_catalogue_size(&mut mesh, entry, lo, hi);
        return Ok(mesh);
    }
    let path = &entry.model_path;
    let obj_dir = path.parent().unwrap_or(Path::new("."));
    let text = read_obj_text(entry)?;
    let (models, tobj_materials) = parse_obj(entry, obj_dir, text)?;
    let mut mesh = Mesh::default();
    let mut opaque = Vec::with_capacity(tobj_materials.len() + 1);
    for m in &tobj_materials {
        let diffuse = m.diffuse.unwrap_or(DEFAULT_DIFFUSE);
        let texture = material_texture(m, obj_dir, path, textures);
        mesh.materials.push(Material { diffuse, texture });
        opaque.push(m.dissolve.unwrap_or(1.0) >= MIN_OPACITY);
    }
    let default_material = mesh.materials.len() as u16;
    mesh.materials.push(Material::colour(DEFAULT_DIFFUSE));
    opaque.push(true);

    let rotation = entry
        .model_rotation
        .unwrap_or([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    for model in &models {
        let m = &model.mesh;
        let material = m
            .material_id
            .map(|i| i as u16)
            .filter(|&i| (i as usize) < tobj_materials.len());
        let material = material.unwrap_or(default_material);
        if !opaque[material as usize] {
            continue;
        }
        append_rotated(&mut mesh, m, &rotation, material);
    }
    if mesh.triangles.is_empty() {
        return Err(Error::Assets {
            path: path.clone(),
            msg: format!(
                "model {} ({}) has no opaque triangles",
                entry.id, entry.name
            ),
        });
    }
    let (lo, hi) = used_bounds(&mesh);
    fit_to_catalogue_size(&mut mesh, entry, lo, hi);
    Ok(mesh)
}

/// The error for an OBJ of `entry` that cannot be read or parsed.
fn cannot_load(entry: &FurnitureEntry, msg: String) -> Error {
    Error::Assets {
        path: entry.model_path.clone(),
        msg: format!("cannot load OBJ of {} ({}): {msg}", entry.id, entry.name),
    }
}

/// Reads the OBJ's bytes, prefixed with an `mtllib` line naming the built-in materials when it has none.
fn read_obj_text(entry: &FurnitureEntry) -> Result<Vec<u8>> {
    let mut text =
        std::fs::read(&entry.model_path).map_err(|e| cannot_load(entry, e.to_string()))?;
    // Sweet Home 3D's own models name Java 3D's built-in materials without an MTL file.
    let has_mtllib = text
        .split(|&b| b == b'\n')
        .any(|l| l.trim_ascii_start().starts_with(b"mtllib"));
    if !has_mtllib {
        let mut with = format!("mtllib {BUILTIN_MTL}\n").into_bytes();
        with.extend_from_slice(&text);
        text = with;
    }
    Ok(text)
}

/// Parses the OBJ text and its MTL (from `obj_dir`, or the built-in palette); unreadable materials become none
/// (logged).
fn parse_obj(
    entry: &FurnitureEntry,
    obj_dir: &Path,
    text: Vec<u8>,
) -> Result<(Vec<tobj::Model>, Vec<tobj::Material>)> {
    let options = tobj::LoadOptions {
        single_index: true,
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
    };
    // tobj panics on some damaged files (face indices past the vertices, a colour of fewer than three numbers in
    // an MTL): a damaged OBJ is an error here, as any other; a damaged MTL falls back to colours, as an unreadable one.
    use crate::core::panic_guard::catch_foreign_panic;
    let loaded = catch_foreign_panic(|| {
        tobj::load_obj_buf(&mut std::io::Cursor::new(text), &options, |mtl: &Path| {
            if mtl == Path::new(BUILTIN_MTL) {
                return tobj::load_mtl_buf(&mut std::io::Cursor::new(builtin_mtl()));
            }
            let file = std::fs::File::open(obj_dir.join(mtl))
                .map_err(|_| tobj::LoadError::OpenFileFailed)?;
            catch_foreign_panic(|| tobj::load_mtl_buf(&mut std::io::BufReader::new(file)))
                .unwrap_or(Err(tobj::LoadError::MaterialParseError))
        })
    })
    .map_err(|panic| {
        cannot_load(
            entry,
            format!("malformed OBJ (the OBJ reader failed: {panic})"),
        )
    })?;
    let (models, materials) = loaded.map_err(|e| cannot_load(entry, e.to_string()))?;
    let tobj_materials = match materials {
        Ok(m) => m,
        Err(e) => {
            tracing::warn!(
                "{}: materials unreadable ({e}); using grey",
                entry.model_path.display()
            );
            Vec::new()
        }
    };
    Ok((models, tobj_materials))
}

/// The diffuse texture of an MTL material, loaded through `textures`; None (logged) when it names none, is
/// missing or cannot be decoded.
fn material_texture(
    m: &tobj::Material,
    obj_dir: &Path,
    path: &Path,
    textures: &mut TextureCache,
) -> Option<Arc<Texture>> {
    match m
        .diffuse_texture
        .as_deref()
        .map(str::trim)
        .filter(|t| !t.is_empty())
    {
        None => None,
        Some(name) => match resolve_texture(obj_dir, name) {
            Some(p) => match textures.get(&p) {
                Ok(t) => Some(t),
                Err(e) => {
                    tracing::warn!("{e}; using the material colour");
                    None
                }
            },
            None => {
                // Some catalogue models name textures they do not ship (or absolute paths of their
                // author's machine): their material colour stands in.
                tracing::debug!(
                    "{}: texture {name:?} not found; using the material colour",
                    path.display()
                );
                None
            }
        },
    }
}

/// Appends one OBJ mesh's vertices (rotated by the row-major 3 × 3 `rotation`), UVs and triangles of `material`.
fn append_rotated(mesh: &mut Mesh, m: &tobj::Mesh, rotation: &[f64; 9], material: u16) {
    let base = mesh.positions.len() as u32;
    let count = m.positions.len() / 3;
    for i in 0..count {
        let p = [
            m.positions[3 * i] as f64,
            m.positions[3 * i + 1] as f64,
            m.positions[3 * i + 2] as f64,
        ];
        let r = rotation;
        mesh.positions.push([
            (r[0] * p[0] + r[1] * p[1] + r[2] * p[2]) as f32,
            (r[3] * p[0] + r[4] * p[1] + r[5] * p[2]) as f32,
            (r[6] * p[0] + r[7] * p[1] + r[8] * p[2]) as f32,
        ]);
        mesh.uvs.push(obj_uv(m, i));
    }
    for t in m.indices.chunks_exact(3) {
        mesh.triangles.push([base + t[0], base + t[1], base + t[2]]);
        mesh.triangle_material.push(material);
    }
}

/// The texture coordinates of vertex `i` of an OBJ mesh (zeros where the OBJ has none).
pub(crate) fn obj_uv(m: &tobj::Mesh, i: usize) -> [f32; 2] {
    if m.texcoords.len() >= 2 * (i + 1) {
        [m.texcoords[2 * i], m.texcoords[2 * i + 1]]
    } else {
        [0.0, 0.0]
    }
}

/// Bounds `(lo, hi)` of the vertices used by the mesh's (kept) triangles; the others do not count.
fn used_bounds(mesh: &Mesh) -> ([f32; 3], [f32; 3]) {
    let mut used = vec![false; mesh.positions.len()];
    for t in &mesh.triangles {
        for &i in t {
            used[i as usize] = true;
        }
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for (p, _) in mesh.positions.iter().zip(&used).filter(|(_, u)| **u) {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

/// Scales the bounds `[lo, hi]` to the entry's width × height × depth, centred on x and z with the bottom at 0.
fn fit_to_catalogue_size(mesh: &mut Mesh, entry: &FurnitureEntry, lo: [f32; 3], hi: [f32; 3]) {
    let target = [
        (entry.width_cm / 100.0) as f32,
        (entry.height_cm / 100.0) as f32,
        (entry.depth_cm / 100.0) as f32,
    ];
    let mut scale = [1.0f32; 3];
    for k in 0..3 {
        let extent = hi[k] - lo[k];
        scale[k] = if extent > 1e-9 {
            target[k] / extent
        } else {
            1.0
        };
    }
    let centre = [(lo[0] + hi[0]) / 2.0, lo[1], (lo[2] + hi[2]) / 2.0];
    for p in &mut mesh.positions {
        for k in 0..3 {
            p[k] = (p[k] - centre[k]) * scale[k];
        }
    }
}
