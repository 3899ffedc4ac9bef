//! Minetest's Home Decor modpack (Debian `minetest-mod-homedecor`; CC-BY-SA-4.0, some WTFPL): low-poly OBJ
//! models without MTL files (a node is a 1 m cube, and pieces fill whole nodes: each is scaled to a real height
//! given in [`PIECES`]), textured by the `tiles = { … }` list of the Lua registration that
//! names the mesh — tile *i* paints the OBJ's *i*-th group (in order of first appearance; the last tile
//! repeats when there are fewer tiles than groups, as Minetest does).
//!
//! The Lua is not run: [`read_library`] finds each `mesh = "X.obj"` of the pieces in [`PIECES`], takes the
//! registration table around it, and reads its description and tiles. A tile is a string (`"a.png"`, texture
//! modifiers after `^` ignored), a table `{ name = …, color = 0xAARRGGBB }` (the colour tints the texture), or a
//! name assigned a string or such a table elsewhere in the modpack (`homedecor.plain_wood`). Textures from
//! other Minetest mods (`default_wood.png`, `wool_white.png`, not in the package) take a documented fallback
//! colour ([`FALLBACK_COLOURS`], else grey), tiles built at run time (`"x_"..colour..".png"`) grey; both logged. Pieces
//! registered in loops, which no literal names, give their tiles in [`PIECES`] as read from the Lua by hand.
//!
//! Minetest shows a node's front towards -z of the OBJ; lernr's models face +z, so the OBJ is turned half a
//! turn about y. Wall-mounted nodes (`paramtype2 = "wallmounted"`: seats, beds and sofas that Home Decor turns
//! by the wall they face) are modelled lying with their top along +z and are stood up by a quarter turn.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::{mesh_size_cm, model_error, ModelFormat};
use crate::core::error::{Error, Result};
use crate::core::labels::ObjectClass;
use crate::sim::catalog::FurnitureEntry;
use crate::sim::mesh::{Material, Mesh, Texture, TextureCache, DEFAULT_DIFFUSE};

pub const CREATOR: &str = "VanessaE and the Home Decor contributors (minetest-mod-homedecor)";
pub const LICENSE: &str = "CC-BY-SA-4.0";

/// How one OBJ group is painted: a texture (tinted), else a colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Tile {
    pub texture: Option<PathBuf>,
    /// Multiplies the texture (Minetest's `color`); the colour itself where there is no texture.
    pub colour: [f32; 3],
}

/// A piece lernr uses: its mesh, its class, the real height it is scaled to (uniformly; Minetest models fill
/// whole nodes, so a desk is 1 m tall and a TV 1.8 m), the quarter turns about +y that put its front at +z
/// where Home Decor models it sideways (the beds), and the tiles of registrations made in loops (texture file
/// names; `None`: read from the Lua).
pub struct Piece {
    pub mesh: &'static str,
    pub class: ObjectClass,
    pub height_cm: f64,
    pub quarters: u8,
    pub tiles: Option<&'static [&'static str]>,
}

const fn piece(mesh: &'static str, class: ObjectClass, height_cm: f64) -> Piece {
    Piece {
        mesh,
        class,
        height_cm,
        quarters: 0,
        tiles: None,
    }
}

/// The Home Decor pieces of lernr's classes.
pub const PIECES: &[Piece] = &[
    piece("homedecor_kitchen_chair.obj", ObjectClass::Chair, 90.0),
    piece("forniture_armchair.obj", ObjectClass::Chair, 85.0),
    piece("lrfurn_armchair.obj", ObjectClass::Chair, 85.0),
    Piece {
        tiles: Some(&["homedecor_office_chair_basic.png"]),
        ..piece(
            "homedecor_office_chair_basic.obj",
            ObjectClass::Chair,
            110.0,
        )
    },
    Piece {
        tiles: Some(&["homedecor_office_chair_upscale.png"]),
        ..piece(
            "homedecor_office_chair_upscale.obj",
            ObjectClass::Chair,
            115.0,
        )
    },
    piece("lrfurn_sofa_short.obj", ObjectClass::Couch, 85.0),
    piece("lrfurn_sofa_long.obj", ObjectClass::Couch, 85.0),
    Piece {
        quarters: 3,
        ..piece("homedecor_bed_regular.obj", ObjectClass::Bed, 95.0)
    },
    Piece {
        quarters: 3,
        ..piece("homedecor_bed_kingsize.obj", ObjectClass::Bed, 95.0)
    },
    piece("homedecor_toilet_closed.obj", ObjectClass::Toilet, 80.0),
    piece("homedecor_bathroom_sink.obj", ObjectClass::Sink, 85.0),
    piece("homedecor_bathtub_clawfoot.obj", ObjectClass::Bathtub, 65.0),
    piece(
        "homedecor_refrigerator.obj",
        ObjectClass::Refrigerator,
        180.0,
    ),
    piece("plasmascreen_tv.obj", ObjectClass::Tv, 75.0),
    piece(
        "homedecor_openframe_bookshelf.obj",
        ObjectClass::Bookshelf,
        100.0,
    ),
    piece("homedecor_3d_bookshelf.obj", ObjectClass::Bookshelf, 100.0),
    piece("homedecor_table_lamp.obj", ObjectClass::Lamp, 55.0),
    piece("homedecor_standing_lamp.obj", ObjectClass::Lamp, 165.0),
    piece("homedecor_desk_lamp.obj", ObjectClass::Lamp, 45.0),
    piece(
        "homedecor_bedroom_wardrobe.obj",
        ObjectClass::Wardrobe,
        200.0,
    ),
    piece("homedecor_desk.obj", ObjectClass::Desk, 76.0),
];
// Left out: the potted flower (its flower is an alpha-cut sprite the rasterizer would draw as a solid cross)
// and the tables (tabletops that stand on separate leg nodes).

/// Colours standing in for textures of other Minetest mods that the Home Decor Lua names but Debian's package
/// does not ship (sRGB, by file-name prefix).
pub const FALLBACK_COLOURS: &[(&str, [f32; 3])] = &[
    ("default_wood", [0.62, 0.47, 0.29]),
    ("default_junglewood", [0.42, 0.26, 0.16]),
    ("default_pine_wood", [0.80, 0.66, 0.46]),
    ("default_water", [0.25, 0.40, 0.65]),
    ("default_glass", [0.80, 0.86, 0.90]),
    ("default_dirt", [0.36, 0.26, 0.16]),
    ("default_gold", [0.85, 0.70, 0.25]),
    ("default_steel", [0.70, 0.70, 0.72]),
    ("wool_white", [0.92, 0.92, 0.90]),
    ("wool_grey", [0.55, 0.55, 0.55]),
    ("wool_dark_grey", [0.30, 0.30, 0.30]),
    ("wool_black", [0.10, 0.10, 0.10]),
    ("flowers_", [0.80, 0.30, 0.40]),
    ("basic_materials_", [0.60, 0.60, 0.62]),
];

/// The fallback colour of a texture name.
fn fallback_colour(name: &str) -> [f32; 3] {
    FALLBACK_COLOURS
        .iter()
        .find(|(prefix, _)| name.starts_with(prefix))
        .map(|(_, c)| *c)
        .unwrap_or(DEFAULT_DIFFUSE)
}

/// Reads the pieces of [`PIECES`] from the modpack folder `dir` (Debian's `…/minetest/mods/homedecor`): every
/// registration of each mesh (its own description and tiles; a mesh registered twice with two textures, as the
/// white and the steel refrigerator, gives two entries), scaled uniformly to the piece's real height.
pub fn read_library(dir: &Path) -> Result<Vec<FurnitureEntry>> {
    let files = ModFiles::scan(dir)?;
    let globals = files.assignments();
    let mut out = Vec::new();
    for piece in PIECES {
        let obj = files.file(piece.mesh).ok_or_else(|| {
            model_error(
                dir,
                format!(
                    "the modpack has no {} (a newer or older package?)",
                    piece.mesh
                ),
            )
        })?;
        let mut registrations = files.registrations_of(piece.mesh, &globals);
        if let Some(tiles) = piece.tiles {
            let description = registrations.first().and_then(|r| r.description.clone());
            let wallmounted = registrations.first().is_some_and(|r| r.wallmounted);
            registrations = vec![Registration {
                description,
                wallmounted,
                tiles: tiles
                    .iter()
                    .map(|t| files.tile(&LuaTile::Texture(t.to_string(), None)))
                    .collect(),
            }];
        }
        if registrations.is_empty() {
            return Err(model_error(
                dir,
                format!("no Lua registration names {} with tiles", piece.mesh),
            ));
        }
        let rotation = (piece.quarters != 0).then(|| super::quarter_turns(piece.quarters));
        for (n, registration) in registrations.into_iter().enumerate() {
            // The size needs the geometry only: no tiles, so no texture is decoded while the library opens.
            let mut mesh = load_mesh(
                &obj,
                &[],
                registration.wallmounted,
                &mut TextureCache::default(),
            )?;
            if let Some(r) = &rotation {
                super::rotate(&mut mesh, r);
            }
            let size = mesh_size_cm(&obj, &mesh)?;
            let scale = piece.height_cm / size[1];
            let stem = piece.mesh.trim_end_matches(".obj");
            out.push(
                super::Piece {
                    library: "homedecor",
                    id: format!("homedecor#{stem}#{n}"),
                    name: registration.description.unwrap_or_else(|| stem.to_string()),
                    // Sinks are matched to rooms by category (`sim::layout`): this one is a bathroom's.
                    category: if piece.class == ObjectClass::Sink {
                        "bathroom".into()
                    } else {
                        String::new()
                    },
                    class: piece.class,
                    model_path: obj.clone(),
                    format: ModelFormat::Minetest {
                        tiles: registration.tiles,
                        wallmounted: registration.wallmounted,
                    },
                    size_cm: [size[0] * scale, piece.height_cm, size[2] * scale],
                    model_rotation: rotation,
                    creator: CREATOR,
                    license: LICENSE.into(),
                }
                .entry(),
            );
        }
    }
    Ok(out)
}

/// Loads a Home Decor OBJ, painting its groups with `tiles` and turning it upright (`wallmounted`: modelled
/// with its top along +z, as Minetest's wall-mounted nodes are) and to face +z.
pub fn load_mesh(
    path: &Path,
    tiles: &[Tile],
    wallmounted: bool,
    textures: &mut TextureCache,
) -> Result<Mesh> {
    let options = tobj::LoadOptions {
        single_index: true,
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
    };
    // tobj panics on some damaged files (face indices past the vertices): that is an error here too.
    let loaded = crate::core::panic_guard::catch_foreign_panic(|| tobj::load_obj(path, &options))
        .map_err(|panic| {
        model_error(path, format!("cannot read the OBJ: malformed ({panic})"))
    })?;
    let (models, _) = loaded.map_err(|e| model_error(path, format!("cannot read the OBJ: {e}")))?;
    let mut mesh = Mesh::default();
    for tile in tiles {
        let texture = tile.texture.as_deref().and_then(|p| match textures.get(p) {
            Ok(t) => Some(tinted(&t, tile.colour)),
            Err(e) => {
                tracing::warn!("{e}; using the tile's colour");
                None
            }
        });
        mesh.materials.push(Material {
            diffuse: tile.colour,
            texture,
        });
    }
    if mesh.materials.is_empty() {
        mesh.materials.push(Material::colour(DEFAULT_DIFFUSE));
    }
    // Groups in order of first appearance; a group named again later keeps its tile.
    let mut group_index: BTreeMap<String, usize> = BTreeMap::new();
    for model in &models {
        let next = group_index.len();
        let group = *group_index.entry(model.name.clone()).or_insert(next);
        let material = group.min(mesh.materials.len() - 1) as u16;
        let m = &model.mesh;
        let base = mesh.positions.len() as u32;
        let count = m.positions.len() / 3;
        for i in 0..count {
            let [x, y, z] = [
                m.positions[3 * i],
                m.positions[3 * i + 1],
                m.positions[3 * i + 2],
            ];
            mesh.positions.push(if wallmounted {
                // A quarter turn about x stands it up (+z → +y); its front (-y) becomes +z.
                [x, z, -y]
            } else {
                // Half a turn about y: Minetest's front (-z) becomes lernr's (+z).
                [-x, y, -z]
            });
            mesh.uvs.push(crate::sim::mesh::obj_uv(m, i));
        }
        for t in m.indices.chunks_exact(3) {
            if t.iter().any(|&i| i as usize >= count) {
                return Err(model_error(path, "a face index is out of range"));
            }
            mesh.triangles.push([base + t[0], base + t[1], base + t[2]]);
            mesh.triangle_material.push(material);
        }
    }
    if mesh.triangles.is_empty() {
        return Err(model_error(path, "the OBJ has no faces"));
    }
    Ok(mesh)
}

/// A texture multiplied by a tint (the same texture when the tint is white).
fn tinted(texture: &Arc<Texture>, tint: [f32; 3]) -> Arc<Texture> {
    if tint == [1.0, 1.0, 1.0] {
        return texture.clone();
    }
    let mut t = (**texture).clone();
    for texel in &mut t.texels {
        for k in 0..3 {
            texel[k] *= tint[k];
        }
    }
    Arc::new(t)
}

/// One registration of a mesh: its description and resolved tiles.
struct Registration {
    description: Option<String>,
    tiles: Vec<Tile>,
    /// `paramtype2 = "wallmounted"` (or `colorwallmounted`): the mesh is modelled with its top along +z.
    wallmounted: bool,
}

/// A tile as the Lua writes it: a texture name with an optional `0xAARRGGBB` tint, or something only the
/// running game could evaluate.
#[derive(Debug, Clone, PartialEq)]
enum LuaTile {
    Texture(String, Option<u32>),
    Unresolved(String),
}

/// The modpack's Lua sources and image files.
struct ModFiles {
    /// Each Lua file, its comments stripped.
    lua: Vec<(PathBuf, String)>,
    /// File name → path, for `.obj` and `.png` files.
    files: BTreeMap<String, PathBuf>,
}

impl ModFiles {
    fn scan(dir: &Path) -> Result<Self> {
        let mut lua = Vec::new();
        let mut files = BTreeMap::new();
        let mut stack = vec![dir.to_path_buf()];
        while let Some(d) = stack.pop() {
            let entries = std::fs::read_dir(&d).map_err(|e| Error::io(&d, e))?;
            let mut paths: Vec<PathBuf> =
                entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
            paths.sort();
            for p in paths {
                if p.is_dir() {
                    stack.push(p);
                    continue;
                }
                let name = p
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                if name.ends_with(".lua") {
                    let bytes = std::fs::read(&p).map_err(|e| Error::io(&p, e))?;
                    lua.push((p, strip_lua_comments(&String::from_utf8_lossy(&bytes))));
                } else if name.ends_with(".obj") || name.ends_with(".png") {
                    files.entry(name).or_insert(p);
                }
            }
        }
        lua.sort();
        Ok(Self { lua, files })
    }

    fn file(&self, name: &str) -> Option<PathBuf> {
        self.files.get(name).cloned()
    }

    /// `name = "string"` and `name = { name = "…", color = 0x… }` and `name = 0x…` assignments anywhere in
    /// the modpack (later files do not override earlier ones).
    fn assignments(&self) -> BTreeMap<String, LuaValue> {
        let mut out = BTreeMap::new();
        for (_, text) in &self.lua {
            for line in text.lines() {
                let line = line.trim().trim_start_matches("local ").trim();
                let Some((name, value)) = line.split_once('=') else {
                    continue;
                };
                let name = name.trim();
                if name.is_empty()
                    || !name
                        .chars()
                        .all(|c| c.is_alphanumeric() || c == '_' || c == '.')
                    || value.starts_with('=')
                {
                    continue;
                }
                if let Some(v) = parse_value(value.trim().trim_end_matches(',')) {
                    out.entry(name.to_string()).or_insert(v);
                }
            }
        }
        out
    }

    /// Every registration table that names `mesh` literally, with its description and tiles.
    fn registrations_of(
        &self,
        mesh: &str,
        globals: &BTreeMap<String, LuaValue>,
    ) -> Vec<Registration> {
        let mut out = Vec::new();
        for (_, text) in &self.lua {
            for quote in ['"', '\''] {
                let needle = format!("{quote}{mesh}{quote}");
                let mut from = 0;
                while let Some(at) = text[from..].find(&needle).map(|i| i + from) {
                    from = at + needle.len();
                    let before = text[..at].trim_end();
                    if !before.ends_with('=')
                        || !before[..before.len() - 1].trim_end().ends_with("mesh")
                    {
                        continue;
                    }
                    let Some(table) = enclosing_table(text, at) else {
                        continue;
                    };
                    let description = field(table, "description").and_then(first_string);
                    let Some(tiles) = field(table, "tiles") else {
                        continue;
                    };
                    let tiles: Vec<Tile> = split_top_level(inner(tiles))
                        .into_iter()
                        .map(|t| self.tile(&lua_tile(t, globals)))
                        .collect();
                    let wallmounted = field(table, "paramtype2")
                        .and_then(whole_string)
                        .is_some_and(|p| p.contains("wallmounted"));
                    if !tiles.is_empty() {
                        out.push(Registration {
                            description,
                            tiles,
                            wallmounted,
                        });
                    }
                }
            }
        }
        out
    }

    /// Resolves a tile to a texture file of the modpack, or a fallback colour (logged).
    fn tile(&self, tile: &LuaTile) -> Tile {
        match tile {
            LuaTile::Texture(name, tint) => {
                let colour = tint.map(argb_colour).unwrap_or([1.0; 3]);
                let file = name.split('^').next().unwrap_or(name).trim();
                match self.files.get(file) {
                    Some(p) => Tile {
                        texture: Some(p.clone()),
                        colour,
                    },
                    None => {
                        tracing::debug!(
                            "homedecor: texture {file} is not in the package; fallback colour"
                        );
                        let c = fallback_colour(file);
                        Tile {
                            texture: None,
                            colour: [c[0] * colour[0], c[1] * colour[1], c[2] * colour[2]],
                        }
                    }
                }
            }
            LuaTile::Unresolved(text) => {
                tracing::debug!("homedecor: tile {text:?} is built at run time; fallback colour");
                Tile {
                    texture: None,
                    colour: DEFAULT_DIFFUSE,
                }
            }
        }
    }
}

/// Runs the Lua-table reader over one Lua source as if it were the modpack's only file: the assignments, then
/// every registration of each mesh of [`PIECES`]. Returns the registrations found (for fuzzing the reader on
/// bytes; textures resolve to fallback colours, as no image file is listed).
pub(crate) fn read_lua_registrations(text: &str) -> usize {
    let files = ModFiles {
        lua: vec![(PathBuf::from("init.lua"), strip_lua_comments(text))],
        files: BTreeMap::new(),
    };
    let globals = files.assignments();
    PIECES
        .iter()
        .map(|piece| files.registrations_of(piece.mesh, &globals).len())
        .sum()
}

/// A value a name is assigned.
#[derive(Debug, Clone, PartialEq)]
enum LuaValue {
    Str(String),
    Number(u32),
    Tile(String, Option<String>),
}

fn parse_value(value: &str) -> Option<LuaValue> {
    if let Some(s) = whole_string(value) {
        return Some(LuaValue::Str(s));
    }
    if let Some(n) = parse_hex(value) {
        return Some(LuaValue::Number(n));
    }
    if value.starts_with('{') && value.ends_with('}') {
        let table = inner(value);
        let name = field(table, "name").and_then(whole_string)?;
        let colour = field(table, "color").map(|c| c.trim().to_string());
        return Some(LuaValue::Tile(name, colour));
    }
    None
}

fn parse_hex(text: &str) -> Option<u32> {
    let t = text.trim();
    let hex = t.strip_prefix("0x").or_else(|| t.strip_prefix("0X"))?;
    u32::from_str_radix(hex, 16).ok()
}

/// `0xAARRGGBB` → sRGB.
fn argb_colour(c: u32) -> [f32; 3] {
    [
        ((c >> 16) & 0xff) as f32 / 255.0,
        ((c >> 8) & 0xff) as f32 / 255.0,
        (c & 0xff) as f32 / 255.0,
    ]
}

/// A tile expression of a `tiles` list.
fn lua_tile(expr: &str, globals: &BTreeMap<String, LuaValue>) -> LuaTile {
    let expr = expr.trim();
    if let Some(s) = whole_string(expr) {
        return LuaTile::Texture(s, None);
    }
    let colour = |c: Option<&str>| -> Option<u32> {
        let c = c?.trim();
        parse_hex(c).or(match globals.get(c) {
            Some(LuaValue::Number(n)) => Some(*n),
            _ => None,
        })
    };
    if expr.starts_with('{') && expr.ends_with('}') {
        let table = inner(expr);
        let tint = colour(field(table, "color"));
        return match field(table, "name").map(str::trim) {
            Some(name) => match whole_string(name) {
                Some(s) => LuaTile::Texture(s, tint),
                None => match globals.get(name) {
                    Some(LuaValue::Str(s)) => LuaTile::Texture(s.clone(), tint),
                    _ => LuaTile::Unresolved(expr.to_string()),
                },
            },
            None => LuaTile::Unresolved(expr.to_string()),
        };
    }
    match globals.get(expr) {
        Some(LuaValue::Str(s)) => LuaTile::Texture(s.clone(), None),
        Some(LuaValue::Tile(s, c)) => LuaTile::Texture(s.clone(), colour(c.as_deref())),
        _ => LuaTile::Unresolved(expr.to_string()),
    }
}

/// Drops `--` comments (not inside strings; `--[[ ]]` blocks to their end).
fn strip_lua_comments(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let bytes = text.as_bytes();
    let mut i = 0;
    let mut quote: Option<u8> = None;
    while i < bytes.len() {
        let b = bytes[i];
        match quote {
            Some(q) => {
                if b == b'\\' && i + 1 < bytes.len() {
                    // The backslash and the whole character it escapes (which may be several bytes).
                    let n = text[i + 1..].chars().next().map_or(0, char::len_utf8);
                    out.push_str(&text[i..i + 1 + n]);
                    i += 1 + n;
                    continue;
                }
                if b == q || b == b'\n' {
                    quote = None;
                }
            }
            None => {
                if b == b'"' || b == b'\'' {
                    quote = Some(b);
                } else if text[i..].starts_with("--") {
                    if text[i + 2..].starts_with("[[") {
                        i = text[i..]
                            .find("]]")
                            .map(|j| i + j + 2)
                            .unwrap_or(bytes.len());
                    } else {
                        i = text[i..].find('\n').map(|j| i + j).unwrap_or(bytes.len());
                    }
                    continue;
                }
            }
        }
        let len = text[i..].chars().next().map(char::len_utf8).unwrap_or(1);
        out.push_str(&text[i..i + len]);
        i += len;
    }
    out
}

/// The `{ … }` table (braces included) that encloses byte `at`. The backward scan counts every brace, so a
/// brace inside a string before `at` can pick a wrong table (none of the package's files has one); the
/// forward match to its end skips strings.
fn enclosing_table(text: &str, at: usize) -> Option<&str> {
    let bytes = text.as_bytes();
    let mut depth = 0i64;
    let mut start = None;
    for i in (0..at).rev() {
        match bytes[i] {
            b'}' => depth += 1,
            b'{' => {
                if depth == 0 {
                    start = Some(i);
                    break;
                }
                depth -= 1;
            }
            _ => {}
        }
    }
    let start = start?;
    let end = matching_brace(text, start)?;
    Some(&text[start..=end])
}

/// The index of the `}` closing the `{` at `start`, skipping strings.
fn matching_brace(text: &str, start: usize) -> Option<usize> {
    let bytes = text.as_bytes();
    let mut depth = 0i64;
    let mut quote: Option<u8> = None;
    let mut i = start;
    while i < bytes.len() {
        let b = bytes[i];
        match quote {
            Some(q) => {
                if b == b'\\' {
                    i += 1;
                } else if b == q {
                    quote = None;
                }
            }
            None => match b {
                b'"' | b'\'' => quote = Some(b),
                b'{' => depth += 1,
                b'}' => {
                    depth -= 1;
                    if depth == 0 {
                        return Some(i);
                    }
                }
                _ => {}
            },
        }
        i += 1;
    }
    None
}

/// The inside of a `{ … }` table.
fn inner(table: &str) -> &str {
    let t = table.trim();
    t.strip_prefix('{')
        .and_then(|t| t.strip_suffix('}'))
        .unwrap_or(t)
}

/// Splits a table's inside at its top-level commas (and semicolons).
fn split_top_level(inner: &str) -> Vec<&str> {
    let bytes = inner.as_bytes();
    let (mut depth, mut quote, mut start) = (0i64, None::<u8>, 0usize);
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let b = bytes[i];
        match quote {
            Some(q) => {
                if b == b'\\' {
                    i += 1;
                } else if b == q {
                    quote = None;
                }
            }
            None => match b {
                b'"' | b'\'' => quote = Some(b),
                b'{' | b'(' | b'[' => depth += 1,
                b'}' | b')' | b']' => depth -= 1,
                b',' | b';' if depth == 0 => {
                    out.push(inner[start..i].trim());
                    start = i + 1;
                }
                _ => {}
            },
        }
        i += 1;
    }
    out.push(inner[start..].trim());
    out.retain(|s| !s.is_empty());
    out
}

/// The value expression of `key = …` at the top level of a table (braces included), if any.
fn field<'a>(table: &'a str, key: &str) -> Option<&'a str> {
    let body = if table.trim_start().starts_with('{') {
        inner(table)
    } else {
        table
    };
    split_top_level(body).into_iter().find_map(|item| {
        let (k, v) = item.split_once('=')?;
        (k.trim() == key).then_some(v.trim())
    })
}

/// A whole string literal (`"a"` or `'a'`), not a concatenation.
fn whole_string(expr: &str) -> Option<String> {
    let e = expr.trim();
    let q = e.chars().next()?;
    if (q != '"' && q != '\'') || e.len() < 2 || !e.ends_with(q) {
        return None;
    }
    let body = &e[1..e.len() - 1];
    (!body.contains(q)).then(|| body.to_string())
}

/// The first string literal of an expression (`S("Sofa")` → `Sofa`).
fn first_string(expr: &str) -> Option<String> {
    let start = expr.find(['"', '\''])?;
    let q = expr.as_bytes()[start] as char;
    let rest = &expr[start + 1..];
    let end = rest.find(q)?;
    Some(rest[..end].to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_are_read_as_the_lua_writes_them() {
        let mut globals = BTreeMap::new();
        globals.insert(
            "homedecor.plain_wood".to_string(),
            parse_value(r#"{ name = "homedecor_generic_wood_plain.png",  color = 0xffa76820 }"#)
                .unwrap(),
        );
        globals.insert(
            "homedecor.color_med_grey".to_string(),
            LuaValue::Number(0xffa0a0a0),
        );
        let tiles = r#"{ "a.png", 'b.png^c.png', { name = "d.png", color = homedecor.color_med_grey },
            homedecor.plain_wood, "x_"..colour..".png" }"#;
        let parsed: Vec<LuaTile> = split_top_level(inner(tiles))
            .into_iter()
            .map(|t| lua_tile(t, &globals))
            .collect();
        assert_eq!(parsed[0], LuaTile::Texture("a.png".into(), None));
        assert_eq!(parsed[1], LuaTile::Texture("b.png^c.png".into(), None));
        assert_eq!(
            parsed[2],
            LuaTile::Texture("d.png".into(), Some(0xffa0a0a0))
        );
        assert_eq!(
            parsed[3],
            LuaTile::Texture("homedecor_generic_wood_plain.png".into(), Some(0xffa76820))
        );
        assert!(matches!(parsed[4], LuaTile::Unresolved(_)));
        assert_eq!(
            argb_colour(0xff102030),
            [16.0 / 255.0, 32.0 / 255.0, 48.0 / 255.0]
        );
    }

    #[test]
    fn the_registration_around_a_mesh_gives_description_and_tiles() {
        let lua = "homedecor.register(\"sink\", { -- a comment { with braces\n description = S(\"Bathroom Sink\"),\n mesh = \"sink.obj\",\n tiles = { \"m.png\", \"w.png\" },\n})\n";
        let text = strip_lua_comments(lua);
        let at = text.find("\"sink.obj\"").unwrap();
        let table = enclosing_table(&text, at).unwrap();
        assert_eq!(
            field(table, "description")
                .and_then(first_string)
                .as_deref(),
            Some("Bathroom Sink")
        );
        assert_eq!(
            split_top_level(inner(field(table, "tiles").unwrap())),
            vec!["\"m.png\"", "\"w.png\""]
        );
    }
}
