//! Procedural furniture: a parametric generator per class, in the spirit of Infinigen Indoors but small —
//! legs, seats, backs and arms for chairs and couches; frames, mattresses, pillows and headboards for beds;
//! carcasses with doors, drawers and shelves for cabinets, wardrobes, bookshelves, nightstands and TV stands;
//! bowls, tanks and tubs for bathrooms; pots and leaf clusters for plants; and so on. Every dimension, part
//! count and style switch is drawn from the piece's seed ([`SimRng`], value-stable), so a seed always gives the
//! same piece, on every machine.
//!
//! Materials: plain colours from per-material palettes (woods, fabrics, leathers, metals, ceramics, plastics),
//! and for wood and fabric sometimes a texture from the folders of Sweet Home 3D's **training** models (never a
//! held-out model's). Generated pieces are training-only ([`super`]).
//!
//! All pieces face +z (their front: a chair's seat edge, a cabinet's doors, a TV's screen), y up, the bottom at
//! y = 0, centred on x and z, in metres.

use std::f32::consts::TAU;
use std::path::PathBuf;

use super::ModelFormat;
use crate::core::labels::ObjectClass;
use crate::core::rng::SimRng;
use crate::sim::catalog::{AssetLibrary, FurnitureEntry};
use crate::sim::classes::{Split, Vocabulary};
use crate::sim::mesh::{Material, Mesh, TextureCache};

pub const CREATOR: &str = "lernr procedural furniture";
pub const LICENSE: &str =
    "generated (MIT OR Apache-2.0, as lernr); textures as their Sweet Home 3D models";

/// One generated piece: its class and seed, and the texture files it may use (chosen when the entry is made).
#[derive(Debug, Clone, PartialEq)]
pub struct Piece {
    pub class: ObjectClass,
    pub seed: u64,
    pub textures: Vec<PathBuf>,
}

/// The random stream of the generators (apart from the layout's streams).
const STREAM: u64 = 11;
/// Seeds of class `c`'s pieces: `SEED_BASE + 1000 · c + k`.
const SEED_BASE: u64 = 700_000;

/// `per_class` pieces of every class, with ids `procedural#<class>#<k>`, sized by their generated bounds.
pub(crate) fn entries(library: &AssetLibrary, per_class: usize) -> Vec<FurnitureEntry> {
    let pool = texture_pool(library);
    let mut out = Vec::new();
    for (ci, class) in ObjectClass::ALL.into_iter().enumerate() {
        for k in 0..per_class {
            let seed = SEED_BASE + 1000 * ci as u64 + k as u64;
            let mut rng = SimRng::new(seed, STREAM + 1);
            let textures = if pool.is_empty() {
                Vec::new()
            } else {
                (0..2).map(|_| rng.pick(&pool).clone()).collect()
            };
            let piece = Piece {
                class,
                seed,
                textures,
            };
            let mesh = build(&piece, &mut TextureCache::default());
            let (lo, hi) = mesh.bounds();
            out.push(
                super::Piece {
                    library: "procedural",
                    id: format!("procedural#{}#{k}", class.name()),
                    name: format!("procedural {} {k}", class.name().replace('_', " ")),
                    // Sinks are matched to rooms by category (`sim::layout`): half for kitchens, half for
                    // bathrooms.
                    category: match (class, k % 2) {
                        (ObjectClass::Sink, 0) => "kitchen".into(),
                        (ObjectClass::Sink, _) => "bathroom".into(),
                        _ => String::new(),
                    },
                    class,
                    model_path: PathBuf::new(),
                    format: ModelFormat::Procedural(piece),
                    size_cm: [0, 1, 2].map(|k| ((hi[k] - lo[k]) * 100.0) as f64),
                    model_rotation: None,
                    creator: CREATOR,
                    license: LICENSE.into(),
                }
                .entry(),
            );
        }
    }
    out
}

/// Wood and fabric textures from the folders of Sweet Home 3D's training models (sorted, deduplicated).
fn texture_pool(library: &AssetLibrary) -> Vec<PathBuf> {
    let vocab = Vocabulary::new(&library.furniture);
    let mut dirs: Vec<PathBuf> = vocab
        .models
        .iter()
        .filter(|m| m.split == Split::Train)
        .filter_map(|m| m.entry.model_path.parent().map(|p| p.to_path_buf()))
        .collect();
    dirs.sort();
    dirs.dedup();
    let mut out = Vec::new();
    for dir in dirs {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().to_lowercase())
                .unwrap_or_default();
            let image = name.ends_with(".jpg") || name.ends_with(".png");
            let material = [
                "wood", "oak", "pine", "fabric", "cloth", "leather", "walnut",
            ]
            .iter()
            .any(|w| name.contains(w));
            if image && material {
                out.push(p);
            }
        }
    }
    out.sort();
    out.dedup();
    out
}

/// Material palettes, sRGB.
const WOODS: &[[f32; 3]] = &[
    [0.62, 0.45, 0.28],
    [0.45, 0.30, 0.18],
    [0.78, 0.64, 0.45],
    [0.30, 0.19, 0.11],
    [0.85, 0.75, 0.58],
    [0.55, 0.35, 0.22],
];
const FABRICS: &[[f32; 3]] = &[
    [0.55, 0.55, 0.58],
    [0.25, 0.30, 0.45],
    [0.70, 0.62, 0.50],
    [0.45, 0.20, 0.18],
    [0.30, 0.42, 0.32],
    [0.85, 0.83, 0.78],
    [0.20, 0.20, 0.22],
    [0.60, 0.48, 0.35],
];
const PAINTS: &[[f32; 3]] = &[
    [0.93, 0.93, 0.91],
    [0.15, 0.15, 0.16],
    [0.70, 0.72, 0.74],
    [0.55, 0.62, 0.66],
    [0.82, 0.78, 0.70],
    [0.35, 0.40, 0.36],
];
const METALS: &[[f32; 3]] = &[
    [0.75, 0.76, 0.78],
    [0.30, 0.30, 0.32],
    [0.60, 0.55, 0.45],
    [0.12, 0.12, 0.13],
];
const CERAMIC: &[[f32; 3]] = &[[0.95, 0.95, 0.94], [0.90, 0.90, 0.88], [0.85, 0.87, 0.88]];
const LEAVES: &[[f32; 3]] = &[
    [0.20, 0.42, 0.18],
    [0.30, 0.50, 0.22],
    [0.15, 0.33, 0.15],
    [0.35, 0.45, 0.20],
];
const POTS: &[[f32; 3]] = &[
    [0.70, 0.38, 0.25],
    [0.90, 0.90, 0.88],
    [0.25, 0.25, 0.27],
    [0.55, 0.50, 0.42],
];

/// Builds a piece's mesh (deterministic in its seed).
pub fn build(piece: &Piece, textures: &mut TextureCache) -> Mesh {
    let mut b = Builder {
        mesh: Mesh::default(),
        rng: SimRng::new(piece.seed, STREAM),
    };
    let wood = b.material_from(WOODS, piece.textures.first(), 0.35, textures);
    let fabric = b.material_from(FABRICS, piece.textures.get(1), 0.25, textures);
    use ObjectClass::*;
    match piece.class {
        Chair => b.chair(wood, fabric),
        Couch => b.couch(wood, fabric),
        Bed => b.bed(wood, fabric),
        DiningTable => b.table(wood, [0.72, 0.78], [0.8, 2.0], [0.7, 1.1]),
        CoffeeTable => b.table(wood, [0.35, 0.48], [0.7, 1.3], [0.45, 0.8]),
        Desk => b.desk(wood),
        Nightstand => b.cabinet(wood, [0.4, 0.6], [0.45, 0.65], [0.35, 0.5], Front::Drawers),
        TvStand => b.cabinet(wood, [1.0, 2.0], [0.4, 0.6], [0.35, 0.5], Front::Open),
        KitchenCabinet => b.kitchen_cabinet(),
        Wardrobe => b.cabinet(wood, [0.8, 1.8], [1.8, 2.3], [0.5, 0.65], Front::Doors),
        Bookshelf => b.bookshelf(wood),
        Tv => b.tv(),
        Refrigerator => b.appliance([0.55, 0.85], [1.5, 2.0], [0.6, 0.75], Appliance::Fridge),
        Oven => b.appliance([0.55, 0.9], [0.85, 0.95], [0.55, 0.65], Appliance::Stove),
        Toilet => b.toilet(),
        Sink => b.sink(wood),
        Bathtub => b.bathtub(),
        Lamp => b.lamp(fabric),
        PottedPlant => b.plant(),
        Cup => b.cup(),
    }
    b.mesh
}

enum Front {
    Drawers,
    Doors,
    Open,
}

enum Appliance {
    Fridge,
    Stove,
}

struct Builder {
    mesh: Mesh,
    rng: SimRng,
}

// The geometry primitives take their dimensions as plain numbers (centre, extents, heights, radii), which reads
// best at the many call sites of the generators.
#[allow(clippy::too_many_arguments)]
impl Builder {
    fn r(&mut self, range: [f32; 2]) -> f32 {
        self.rng.range(range[0] as f64, range[1] as f64) as f32
    }
    fn chance(&mut self, p: f64) -> bool {
        self.rng.unit() < p
    }
    fn colour(&mut self, palette: &[[f32; 3]]) -> u16 {
        let base = *self.rng.pick(palette);
        let jitter = self.rng.range(0.9, 1.1) as f32;
        self.add_material(Material::colour(base.map(|c| (c * jitter).clamp(0.0, 1.0))))
    }
    fn add_material(&mut self, m: Material) -> u16 {
        self.mesh.materials.push(m);
        (self.mesh.materials.len() - 1) as u16
    }
    /// A palette colour, or with probability `p_texture` the texture (when there is one and it loads).
    fn material_from(
        &mut self,
        palette: &[[f32; 3]],
        texture: Option<&PathBuf>,
        p_texture: f64,
        cache: &mut TextureCache,
    ) -> u16 {
        let textured = self.chance(p_texture);
        let colour = self.colour(palette);
        if let (true, Some(path)) = (textured, texture) {
            if let Ok(t) = cache.get(path) {
                self.mesh.materials[colour as usize].texture = Some(t);
            }
        }
        colour
    }

    fn cuboid(&mut self, lo: [f32; 3], hi: [f32; 3], material: u16) {
        self.mesh.push_box(lo, hi, [0.5, 0.5], material);
    }
    /// A box centred at (x, z) from y0 to y1.
    fn block(&mut self, x: f32, z: f32, sx: f32, sz: f32, y0: f32, y1: f32, material: u16) {
        self.cuboid(
            [x - sx / 2.0, y0, z - sz / 2.0],
            [x + sx / 2.0, y1, z + sz / 2.0],
            material,
        );
    }
    /// A frustum about the vertical axis through (x, z): radius r0 at y0, r1 at y1, with caps.
    fn cylinder(
        &mut self,
        x: f32,
        z: f32,
        y0: f32,
        y1: f32,
        r0: f32,
        r1: f32,
        segments: usize,
        material: u16,
    ) {
        let m = &mut self.mesh;
        let ring = |y: f32, r: f32| -> Vec<[f32; 3]> {
            (0..segments)
                .map(|i| {
                    let a = TAU * i as f32 / segments as f32;
                    [x + r * a.cos(), y, z + r * a.sin()]
                })
                .collect()
        };
        let (bottom, top) = (ring(y0, r0), ring(y1, r1));
        for i in 0..segments {
            let j = (i + 1) % segments;
            let u0 = i as f32 / segments as f32;
            let u1 = (i + 1) as f32 / segments as f32;
            m.push_quad(
                [bottom[i], bottom[j], top[j], top[i]],
                [[u0, 0.0], [u1, 0.0], [u1, 1.0], [u0, 1.0]],
                material,
            );
        }
        for (ring, y) in [(&bottom, y0), (&top, y1)] {
            let base = m.positions.len() as u32;
            m.positions.push([x, y, z]);
            m.uvs.push([0.5, 0.5]);
            for p in ring.iter() {
                m.positions.push(*p);
                m.uvs.push([0.5, 0.5]);
            }
            for i in 0..segments as u32 {
                let j = (i + 1) % segments as u32;
                m.triangles.push([base, base + 1 + i, base + 1 + j]);
                m.triangle_material.push(material);
            }
        }
    }
    /// A low-poly ellipsoid.
    fn blob(&mut self, c: [f32; 3], radii: [f32; 3], material: u16) {
        let (rings, segments) = (5usize, 8usize);
        let m = &mut self.mesh;
        let base = m.positions.len() as u32;
        for i in 0..=rings {
            let phi = std::f32::consts::PI * i as f32 / rings as f32;
            for j in 0..segments {
                let theta = TAU * j as f32 / segments as f32;
                m.positions.push([
                    c[0] + radii[0] * phi.sin() * theta.cos(),
                    c[1] + radii[1] * phi.cos(),
                    c[2] + radii[2] * phi.sin() * theta.sin(),
                ]);
                m.uvs
                    .push([j as f32 / segments as f32, i as f32 / rings as f32]);
            }
        }
        for i in 0..rings as u32 {
            for j in 0..segments as u32 {
                let j1 = (j + 1) % segments as u32;
                let a = base + i * segments as u32 + j;
                let b = base + i * segments as u32 + j1;
                let c2 = base + (i + 1) * segments as u32 + j1;
                let d = base + (i + 1) * segments as u32 + j;
                m.triangles.push([a, b, c2]);
                m.triangles.push([a, c2, d]);
                m.triangle_material.extend_from_slice(&[material, material]);
            }
        }
    }
    /// Four legs under a rectangle (w × d) from 0 to `height`, inset by `inset`; square or round.
    fn legs(
        &mut self,
        w: f32,
        d: f32,
        height: f32,
        thick: f32,
        inset: f32,
        round: bool,
        material: u16,
    ) {
        for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
            let x = sx * (w / 2.0 - inset - thick / 2.0);
            let z = sz * (d / 2.0 - inset - thick / 2.0);
            if round {
                self.cylinder(x, z, 0.0, height, thick / 2.0, thick / 2.5, 8, material);
            } else {
                self.block(x, z, thick, thick, 0.0, height, material);
            }
        }
    }

    fn chair(&mut self, wood: u16, fabric: u16) {
        let armchair = self.chance(0.3);
        let w = if armchair {
            self.r([0.65, 0.9])
        } else {
            self.r([0.4, 0.55])
        };
        let d = if armchair {
            self.r([0.65, 0.9])
        } else {
            self.r([0.42, 0.55])
        };
        let seat_h = self.r([0.40, 0.48]);
        let back_h = self.r([0.35, 0.55]);
        let frame = if self.chance(0.3) {
            self.colour(METALS)
        } else {
            wood
        };
        let upholstered = armchair || self.chance(0.4);
        let seat = if upholstered { fabric } else { frame };
        let thick = if upholstered {
            self.r([0.06, 0.14])
        } else {
            self.r([0.025, 0.05])
        };
        if armchair && self.chance(0.6) {
            // Solid base.
            self.block(0.0, 0.0, w, d, 0.0, seat_h - thick, seat);
        } else {
            let leg = self.r([0.025, 0.05]);
            let round = self.chance(0.4);
            self.legs(w, d, seat_h - thick, leg, 0.01, round, frame);
        }
        self.block(0.0, 0.0, w, d, seat_h - thick, seat_h, seat);
        let back_t = self.r([0.03, 0.12]);
        let back = if upholstered || self.chance(0.5) {
            seat
        } else {
            frame
        };
        if self.chance(0.5) || upholstered {
            self.block(
                0.0,
                -d / 2.0 + back_t / 2.0,
                w,
                back_t,
                seat_h,
                seat_h + back_h,
                back,
            );
        } else {
            // Slats between two posts.
            let post = 0.035;
            for sx in [-1.0, 1.0] {
                self.block(
                    sx * (w / 2.0 - post / 2.0),
                    -d / 2.0 + post / 2.0,
                    post,
                    post,
                    seat_h,
                    seat_h + back_h,
                    frame,
                );
            }
            let slats = 2 + self.rng.index(3);
            for i in 0..slats {
                let y = seat_h + back_h * (0.3 + 0.65 * (i as f32 + 1.0) / slats as f32);
                self.block(
                    0.0,
                    -d / 2.0 + post / 2.0,
                    w - 2.0 * post,
                    0.02,
                    y - 0.04,
                    y,
                    frame,
                );
            }
        }
        if armchair {
            let arm_w = self.r([0.06, 0.14]);
            let arm_h = self.r([0.15, 0.25]);
            for sx in [-1.0, 1.0] {
                self.block(
                    sx * (w / 2.0 - arm_w / 2.0),
                    0.0,
                    arm_w,
                    d,
                    seat_h,
                    seat_h + arm_h,
                    seat,
                );
            }
        }
    }

    fn couch(&mut self, wood: u16, fabric: u16) {
        let seats = 2 + self.rng.index(3);
        let seat_w = self.r([0.5, 0.7]);
        let arm_w = self.r([0.08, 0.25]);
        let w = seats as f32 * seat_w + 2.0 * arm_w;
        let d = self.r([0.8, 1.0]);
        let foot = self.r([0.0, 0.15]);
        // Feet under 2 cm are none: the body stands on the floor.
        let foot = if foot > 0.02 { foot } else { 0.0 };
        let seat_h = self.r([0.38, 0.48]);
        let back_h = self.r([0.75, 0.95]);
        let back_t = self.r([0.15, 0.25]);
        let arm_h = self.r([0.55, 0.7]);
        let body = fabric;
        let cushions = if self.chance(0.5) {
            fabric
        } else {
            self.colour(FABRICS)
        };
        if foot > 0.0 {
            let leg = if self.chance(0.5) {
                wood
            } else {
                self.colour(METALS)
            };
            let round = self.chance(0.5);
            self.legs(w, d, foot, 0.04, 0.05, round, leg);
        }
        let base_top = seat_h - 0.12;
        self.block(0.0, 0.0, w, d, foot, base_top, body);
        self.block(0.0, -d / 2.0 + back_t / 2.0, w, back_t, foot, back_h, body);
        for sx in [-1.0, 1.0] {
            self.block(
                sx * (w / 2.0 - arm_w / 2.0),
                0.0,
                arm_w,
                d,
                foot,
                arm_h,
                body,
            );
        }
        let inner = w - 2.0 * arm_w;
        let cw = inner / seats as f32;
        for i in 0..seats {
            let x = -inner / 2.0 + cw * (i as f32 + 0.5);
            self.block(
                x,
                back_t / 2.0,
                cw - 0.01,
                d - back_t,
                base_top,
                seat_h,
                cushions,
            );
            if self.chance(0.7) {
                self.block(
                    x,
                    -d / 2.0 + back_t + 0.06,
                    cw - 0.02,
                    0.12,
                    seat_h,
                    back_h - 0.05,
                    cushions,
                );
            }
        }
    }

    fn bed(&mut self, wood: u16, fabric: u16) {
        let double = self.chance(0.6);
        let w = if double {
            self.r([1.4, 1.9])
        } else {
            self.r([0.9, 1.1])
        };
        let l = self.r([1.95, 2.2]);
        let frame_h = self.r([0.2, 0.4]);
        let mattress = self.r([0.15, 0.3]);
        let frame = if self.chance(0.7) { wood } else { fabric };
        let sheet = self.colour(FABRICS);
        let pillow = self.colour(CERAMIC);
        self.block(0.0, 0.0, w, l, 0.0, frame_h, frame);
        self.block(
            0.0,
            0.02,
            w - 0.04,
            l - 0.06,
            frame_h,
            frame_h + mattress,
            sheet,
        );
        if self.chance(0.6) {
            // A blanket over the lower two thirds.
            let blanket = self.colour(FABRICS);
            self.block(
                0.0,
                l / 6.0,
                w,
                l * 2.0 / 3.0,
                frame_h + mattress * 0.5,
                frame_h + mattress + 0.03,
                blanket,
            );
        }
        let head_h = self.r([0.8, 1.3]);
        self.block(0.0, -l / 2.0 + 0.04, w + 0.04, 0.08, 0.0, head_h, frame);
        if self.chance(0.5) {
            let foot_h = frame_h + mattress * self.r([0.5, 1.8]);
            self.block(0.0, l / 2.0 - 0.03, w + 0.04, 0.06, 0.0, foot_h, frame);
        }
        let pillows = if double { 2 } else { 1 };
        for i in 0..pillows {
            let x = if pillows == 1 {
                0.0
            } else {
                (i as f32 - 0.5) * w / 2.0
            };
            self.blob(
                [x, frame_h + mattress + 0.05, -l / 2.0 + 0.3],
                [w / (2.5 * pillows as f32), 0.07, 0.17],
                pillow,
            );
        }
    }

    fn table(&mut self, wood: u16, height: [f32; 2], width: [f32; 2], depth: [f32; 2]) {
        let h = self.r(height);
        let w = self.r(width);
        let round = self.chance(0.25);
        let d = if round {
            w.min(1.3)
        } else {
            self.r(depth).min(w)
        };
        let w = if round { d } else { w };
        let top_t = self.r([0.025, 0.06]);
        let top = if self.chance(0.2) {
            self.colour(PAINTS)
        } else {
            wood
        };
        let leg_m = if self.chance(0.3) {
            self.colour(METALS)
        } else {
            wood
        };
        if round {
            self.cylinder(0.0, 0.0, h - top_t, h, w / 2.0, w / 2.0, 20, top);
        } else {
            self.block(0.0, 0.0, w, d, h - top_t, h, top);
        }
        if round || self.chance(0.2) {
            let r = self.r([0.04, 0.08]);
            self.cylinder(0.0, 0.0, 0.0, h - top_t, r, r, 10, leg_m);
            self.cylinder(
                0.0,
                0.0,
                0.0,
                0.03,
                d.min(w) * 0.3,
                d.min(w) * 0.3,
                14,
                leg_m,
            );
        } else {
            let leg = self.r([0.035, 0.08]);
            let inset = self.r([0.02, 0.12]);
            let round = self.chance(0.4);
            self.legs(w, d, h - top_t, leg, inset, round, leg_m);
            if self.chance(0.5) {
                // Apron.
                self.block(
                    0.0,
                    0.0,
                    w - 2.0 * inset,
                    d - 2.0 * inset,
                    h - top_t - 0.08,
                    h - top_t,
                    top,
                );
            }
            if h < 0.55 && self.chance(0.5) {
                // A shelf under a coffee table.
                self.block(0.0, 0.0, w - 2.0 * inset, d - 2.0 * inset, 0.1, 0.13, top);
            }
        }
    }

    fn desk(&mut self, wood: u16) {
        let h = self.r([0.72, 0.78]);
        let w = self.r([1.0, 1.8]);
        let d = self.r([0.55, 0.8]);
        let top_t = 0.03;
        self.block(0.0, 0.0, w, d, h - top_t, h, wood);
        let body = if self.chance(0.5) {
            wood
        } else {
            self.colour(PAINTS)
        };
        let handle = self.colour(METALS);
        let pedestal_w = self.r([0.35, 0.5]);
        let side = if self.chance(0.5) { 1.0 } else { -1.0 };
        let px = side * (w / 2.0 - pedestal_w / 2.0);
        self.block(px, 0.0, pedestal_w, d - 0.04, 0.0, h - top_t, body);
        let drawers = 2 + self.rng.index(3);
        for i in 0..drawers {
            let y = (h - top_t) * (i as f32 + 0.5) / drawers as f32;
            self.block(
                px,
                d / 2.0 - 0.01,
                pedestal_w * 0.3,
                0.03,
                y - 0.01,
                y + 0.01,
                handle,
            );
            self.block(
                px,
                d / 2.0 - 0.02,
                pedestal_w - 0.02,
                0.01,
                y + (h - top_t) / drawers as f32 / 2.0 - 0.006,
                y + (h - top_t) / drawers as f32 / 2.0,
                handle,
            );
        }
        if self.chance(0.5) {
            self.block(-px, 0.0, 0.04, d - 0.04, 0.0, h - top_t, body);
        } else {
            self.block(
                -side * (w / 2.0 - 0.03),
                -d / 2.0 + 0.03,
                0.05,
                0.05,
                0.0,
                h - top_t,
                body,
            );
            self.block(
                -side * (w / 2.0 - 0.03),
                d / 2.0 - 0.03,
                0.05,
                0.05,
                0.0,
                h - top_t,
                body,
            );
        }
        if self.chance(0.6) {
            self.block(
                0.0,
                -d / 2.0 + 0.01,
                w - 0.1,
                0.02,
                h * 0.35,
                h - top_t,
                body,
            );
        }
    }

    fn cabinet(
        &mut self,
        wood: u16,
        width: [f32; 2],
        height: [f32; 2],
        depth: [f32; 2],
        front: Front,
    ) {
        let w = self.r(width);
        let h = self.r(height);
        let d = self.r(depth);
        let body = if self.chance(0.6) {
            wood
        } else {
            self.colour(PAINTS)
        };
        let fronts = if self.chance(0.5) {
            body
        } else {
            self.colour(PAINTS)
        };
        let handle = self.colour(METALS);
        let foot = if self.chance(0.5) {
            self.r([0.03, 0.15])
        } else {
            0.0
        };
        if foot > 0.0 {
            let round = self.chance(0.5);
            self.legs(w, d, foot, 0.04, 0.02, round, body);
        }
        self.block(0.0, 0.0, w, d, foot, h, body);
        let face = d / 2.0;
        match front {
            Front::Drawers => {
                let n = 1 + self.rng.index(3);
                let span = (h - foot) / n as f32;
                for i in 0..n {
                    let y0 = foot + span * i as f32 + 0.01;
                    self.cuboid(
                        [-w / 2.0 + 0.015, y0, face],
                        [w / 2.0 - 0.015, y0 + span - 0.02, face + 0.015],
                        fronts,
                    );
                    self.block(
                        0.0,
                        face + 0.025,
                        w * 0.25,
                        0.02,
                        y0 + span / 2.0 - 0.01,
                        y0 + span / 2.0 + 0.01,
                        handle,
                    );
                }
            }
            Front::Doors => {
                let n = 2 + self.rng.index(2);
                let dw = w / n as f32;
                for i in 0..n {
                    let x0 = -w / 2.0 + dw * i as f32 + 0.008;
                    self.cuboid(
                        [x0, foot + 0.02, face],
                        [x0 + dw - 0.016, h - 0.02, face + 0.02],
                        fronts,
                    );
                    let hx = if i % 2 == 0 {
                        x0 + dw - 0.06
                    } else {
                        x0 + 0.05
                    };
                    self.cuboid(
                        [hx, h * 0.45, face + 0.02],
                        [hx + 0.015, h * 0.6, face + 0.04],
                        handle,
                    );
                }
            }
            Front::Open => {
                // Compartments: a dark inside with dividers, a drawer row sometimes.
                let inside = self.colour(&[[0.12, 0.10, 0.09], [0.2, 0.18, 0.15]]);
                let n = 2 + self.rng.index(3);
                let cw = w / n as f32;
                for i in 0..n {
                    let x0 = -w / 2.0 + cw * i as f32 + 0.02;
                    let closed = self.chance(0.4);
                    let m = if closed { fronts } else { inside };
                    self.cuboid(
                        [x0, foot + 0.03, face - 0.01],
                        [
                            x0 + cw - 0.04,
                            h - 0.03,
                            face + if closed { 0.015 } else { 0.0 },
                        ],
                        m,
                    );
                }
            }
        }
    }

    fn kitchen_cabinet(&mut self) {
        let w = self.r([0.4, 1.2]);
        let h = self.r([0.85, 0.92]);
        let d = self.r([0.55, 0.62]);
        let body = self.colour(PAINTS);
        let counter = self.colour(&[
            [0.2, 0.2, 0.2],
            [0.85, 0.85, 0.82],
            [0.55, 0.45, 0.35],
            [0.4, 0.42, 0.45],
        ]);
        let handle = self.colour(METALS);
        self.block(0.0, -0.03, w, d - 0.06, 0.1, h - 0.04, body);
        let plinth = self.colour(&[[0.12, 0.12, 0.12], [0.3, 0.3, 0.3]]);
        self.block(0.0, -0.05, w - 0.02, d - 0.12, 0.0, 0.1, plinth);
        self.block(0.0, 0.0, w + 0.01, d, h - 0.04, h, counter);
        let face = d / 2.0 - 0.03;
        let drawer_row = self.chance(0.6);
        let top = if drawer_row { h - 0.22 } else { h - 0.06 };
        let n = if w > 0.7 { 2 } else { 1 };
        let dw = w / n as f32;
        for i in 0..n {
            let x0 = -w / 2.0 + dw * i as f32 + 0.005;
            self.cuboid([x0, 0.12, face], [x0 + dw - 0.01, top, face + 0.02], body);
            self.cuboid(
                [x0 + dw / 2.0 - 0.08, top - 0.06, face + 0.02],
                [x0 + dw / 2.0 + 0.08, top - 0.045, face + 0.04],
                handle,
            );
            if drawer_row {
                self.cuboid(
                    [x0, top + 0.01, face],
                    [x0 + dw - 0.01, h - 0.05, face + 0.02],
                    body,
                );
                self.cuboid(
                    [x0 + dw / 2.0 - 0.06, h - 0.13, face + 0.02],
                    [x0 + dw / 2.0 + 0.06, h - 0.115, face + 0.04],
                    handle,
                );
            }
        }
    }

    fn bookshelf(&mut self, wood: u16) {
        let w = self.r([0.6, 1.4]);
        let h = self.r([1.0, 2.2]);
        let d = self.r([0.25, 0.4]);
        let t = self.r([0.018, 0.04]);
        let body = if self.chance(0.7) {
            wood
        } else {
            self.colour(PAINTS)
        };
        self.block(0.0, -d / 2.0 + 0.005, w, 0.01, 0.0, h, body);
        for sx in [-1.0, 1.0] {
            self.block(sx * (w / 2.0 - t / 2.0), 0.0, t, d, 0.0, h, body);
        }
        let shelves = ((h / self.r([0.28, 0.4])) as usize).max(2);
        let span = (h - t) / shelves as f32;
        let book_colours: Vec<u16> = (0..4).map(|_| self.colour(FABRICS)).collect();
        for i in 0..=shelves {
            let y = span * i as f32;
            self.block(0.0, 0.0, w - 2.0 * t, d, y, y + t, body);
            if i == shelves || !self.chance(0.8) {
                continue;
            }
            // Books: runs of thin boxes of random heights.
            let mut x = -w / 2.0 + t + 0.01;
            let end = w / 2.0 - t - self.r([0.0, 0.3]) * w;
            while x < end {
                let bw = self.r([0.02, 0.05]);
                let bh = self.r([0.6, 0.9]) * (span - t);
                let colour = book_colours[self.rng.index(book_colours.len())];
                let front = d / 2.0 - self.r([0.02, 0.08]);
                self.cuboid(
                    [x, y + t, -d / 2.0 + 0.02],
                    [x + bw, y + t + bh, front],
                    colour,
                );
                x += bw + 0.003;
            }
        }
    }

    fn tv(&mut self) {
        let diag = self.r([0.8, 1.65]);
        let w = diag * 0.87;
        let h = diag * 0.49;
        let frame = self.colour(&[[0.08, 0.08, 0.09], [0.15, 0.15, 0.16], [0.6, 0.6, 0.62]]);
        let screen = self.colour(&[[0.02, 0.02, 0.03], [0.05, 0.06, 0.08], [0.1, 0.12, 0.16]]);
        let stand = self.chance(0.7);
        let lift = if stand { self.r([0.05, 0.12]) } else { 0.0 };
        let t = self.r([0.03, 0.08]);
        self.block(0.0, 0.0, w, t, lift, lift + h, frame);
        self.cuboid(
            [-w / 2.0 + 0.015, lift + 0.015, t / 2.0],
            [w / 2.0 - 0.015, lift + h - 0.02, t / 2.0 + 0.004],
            screen,
        );
        if stand {
            self.block(0.0, 0.0, 0.08, 0.04, 0.0, lift + 0.1, frame);
            let foot_w = w * self.r([0.25, 0.5]);
            self.block(0.0, 0.0, foot_w, 0.22, 0.0, 0.015, frame);
        }
    }

    fn appliance(&mut self, width: [f32; 2], height: [f32; 2], depth: [f32; 2], kind: Appliance) {
        let w = self.r(width);
        let h = self.r(height);
        let d = self.r(depth);
        let body = self.colour(&[
            [0.93, 0.93, 0.92],
            [0.72, 0.73, 0.75],
            [0.2, 0.2, 0.21],
            [0.85, 0.85, 0.83],
        ]);
        let handle = self.colour(METALS);
        self.block(0.0, 0.0, w, d, 0.0, h, body);
        let face = d / 2.0;
        match kind {
            Appliance::Fridge => {
                let split = h * self.r([0.3, 0.65]);
                let sides = self.chance(0.2);
                if sides {
                    self.cuboid([-0.004, 0.02, face], [0.004, h - 0.02, face + 0.01], handle);
                } else {
                    self.cuboid(
                        [-w / 2.0 + 0.01, split - 0.005, face],
                        [w / 2.0 - 0.01, split + 0.005, face + 0.01],
                        handle,
                    );
                }
                for (y0, y1) in [
                    (split * 0.6, split - 0.05),
                    (split + 0.05, split + (h - split) * 0.5),
                ] {
                    self.cuboid(
                        [w / 2.0 - 0.07, y0, face + 0.01],
                        [w / 2.0 - 0.05, y1, face + 0.04],
                        handle,
                    );
                }
            }
            Appliance::Stove => {
                let glass = self.colour(&[[0.05, 0.05, 0.06], [0.15, 0.15, 0.17]]);
                self.cuboid(
                    [-w / 2.0 + 0.05, h * 0.15, face],
                    [w / 2.0 - 0.05, h * 0.7, face + 0.01],
                    glass,
                );
                self.cuboid(
                    [-w / 2.0 + 0.06, h * 0.74, face + 0.01],
                    [w / 2.0 - 0.06, h * 0.76, face + 0.04],
                    handle,
                );
                // Hob and knobs.
                self.block(0.0, 0.0, w - 0.02, d - 0.02, h, h + 0.01, glass);
                let burners = if w > 0.7 { 3 } else { 2 };
                for i in 0..burners {
                    for j in 0..2 {
                        let x = -w / 2.0 + w * (i as f32 + 0.5) / burners as f32;
                        let z = -d / 4.0 + j as f32 * d / 2.0;
                        self.cylinder(x, z, h + 0.01, h + 0.02, 0.08, 0.08, 10, handle);
                    }
                    let x = -w / 2.0 + w * (i as f32 + 0.5) / burners as f32;
                    self.cuboid(
                        [x - 0.02, h * 0.84, face],
                        [x + 0.02, h * 0.88, face + 0.03],
                        handle,
                    );
                }
            }
        }
    }

    fn toilet(&mut self) {
        let white = self.colour(CERAMIC);
        let seat = if self.chance(0.3) {
            self.colour(WOODS)
        } else {
            white
        };
        let bowl_h = self.r([0.38, 0.43]);
        let bowl_d = self.r([0.45, 0.55]);
        let bowl_w = self.r([0.33, 0.4]);
        let tank = self.chance(0.75);
        let tank_d = if tank { self.r([0.15, 0.22]) } else { 0.1 };
        let d = bowl_d + tank_d;
        let bowl_z = -d / 2.0 + tank_d + bowl_d / 2.0 - 0.05;
        self.cylinder(
            0.0,
            bowl_z,
            0.0,
            bowl_h * 0.6,
            bowl_w * 0.3,
            bowl_w * 0.4,
            12,
            white,
        );
        self.blob(
            [0.0, bowl_h * 0.75, bowl_z],
            [bowl_w / 2.0, bowl_h * 0.25, bowl_d / 2.0],
            white,
        );
        self.blob(
            [0.0, bowl_h + 0.01, bowl_z + 0.02],
            [bowl_w / 2.0 + 0.01, 0.02, bowl_d / 2.0 + 0.01],
            seat,
        );
        if tank {
            let tank_h = self.r([0.3, 0.45]);
            let tank_w = self.r([0.36, 0.45]);
            self.block(
                0.0,
                -d / 2.0 + tank_d / 2.0,
                tank_w,
                tank_d,
                bowl_h * 0.8,
                bowl_h + tank_h,
                white,
            );
            self.block(
                0.0,
                -d / 2.0 + tank_d / 2.0,
                tank_w + 0.02,
                tank_d + 0.02,
                bowl_h + tank_h,
                bowl_h + tank_h + 0.02,
                white,
            );
        } else {
            self.block(
                0.0,
                -d / 2.0 + 0.05,
                0.25,
                0.1,
                bowl_h * 0.5,
                bowl_h + 0.05,
                white,
            );
        }
    }

    fn sink(&mut self, wood: u16) {
        let white = self.colour(CERAMIC);
        let steel = self.colour(METALS);
        let w = self.r([0.45, 0.9]);
        let d = self.r([0.4, 0.55]);
        let h = self.r([0.8, 0.9]);
        let style = self.rng.index(3);
        match style {
            0 => {
                // Pedestal washbasin.
                self.cylinder(0.0, -0.05, 0.0, h - 0.15, 0.1, 0.08, 10, white);
            }
            1 => {
                // Vanity cabinet.
                let body = if self.chance(0.5) {
                    wood
                } else {
                    self.colour(PAINTS)
                };
                self.block(0.0, 0.0, w, d, 0.0, h - 0.12, body);
                let handle = self.colour(METALS);
                self.cuboid(
                    [-0.08, h - 0.3, d / 2.0],
                    [0.08, h - 0.285, d / 2.0 + 0.02],
                    handle,
                );
            }
            _ => {
                // A basin on a metal stand.
                self.legs(w, d, h - 0.15, 0.03, 0.03, true, steel);
            }
        }
        // Basin: a shallow tub with a rim, its hollow shown by a darker inside.
        let inside = self.colour(&[[0.8, 0.8, 0.8], [0.7, 0.72, 0.74]]);
        self.block(0.0, 0.0, w, d, h - 0.15, h, white);
        self.cuboid(
            [-w / 2.0 + 0.05, h - 0.005, -d / 2.0 + 0.12],
            [w / 2.0 - 0.05, h + 0.001, d / 2.0 - 0.05],
            inside,
        );
        // Tap.
        self.cylinder(0.0, -d / 2.0 + 0.06, h, h + 0.15, 0.015, 0.015, 8, steel);
        self.block(0.0, -d / 2.0 + 0.11, 0.03, 0.12, h + 0.13, h + 0.16, steel);
    }

    fn bathtub(&mut self) {
        let white = self.colour(CERAMIC);
        let l = self.r([1.5, 1.85]);
        let w = self.r([0.7, 0.85]);
        let h = self.r([0.5, 0.62]);
        let inside = self.colour(&[[0.82, 0.84, 0.86], [0.75, 0.78, 0.8]]);
        let clawfoot = self.chance(0.25);
        let lift = if clawfoot { 0.12 } else { 0.0 };
        if clawfoot {
            let metal = self.colour(METALS);
            self.legs(l, w, lift, 0.06, 0.12, true, metal);
            self.blob(
                [0.0, lift + (h - lift) / 2.0, 0.0],
                [l / 2.0, (h - lift) / 2.0, w / 2.0],
                white,
            );
        } else {
            self.block(0.0, 0.0, l, w, 0.0, h, white);
        }
        let rim = 0.07;
        self.cuboid(
            [-l / 2.0 + rim, h - 0.002, -w / 2.0 + rim],
            [l / 2.0 - rim, h + 0.001, w / 2.0 - rim],
            inside,
        );
        let steel = self.colour(METALS);
        self.cylinder(-l / 2.0 + 0.1, 0.0, h, h + 0.1, 0.015, 0.015, 8, steel);
    }

    fn lamp(&mut self, fabric: u16) {
        let floor = self.chance(0.5);
        let h = if floor {
            self.r([1.3, 1.8])
        } else {
            self.r([0.35, 0.65])
        };
        let base = self.colour(METALS);
        let shade = if self.chance(0.5) {
            fabric
        } else {
            self.colour(&[[0.95, 0.92, 0.85], [0.9, 0.88, 0.8], [0.85, 0.85, 0.85]])
        };
        let base_r = if floor {
            self.r([0.12, 0.2])
        } else {
            self.r([0.07, 0.12])
        };
        if self.chance(0.5) || floor {
            self.cylinder(0.0, 0.0, 0.0, 0.03, base_r, base_r, 14, base);
        } else {
            let body = self.colour(CERAMIC);
            self.blob([0.0, h * 0.25, 0.0], [base_r, h * 0.25, base_r], body);
        }
        let shade_h = if floor {
            self.r([0.25, 0.4])
        } else {
            self.r([0.15, 0.25])
        };
        self.cylinder(0.0, 0.0, 0.0, h - shade_h * 0.7, 0.012, 0.012, 8, base);
        let (r0, r1) = (self.r([0.12, 0.25]), self.r([0.08, 0.2]));
        let scale = if floor { 1.0 } else { 0.7 };
        self.cylinder(0.0, 0.0, h - shade_h, h, r0 * scale, r1 * scale, 16, shade);
    }

    fn plant(&mut self) {
        let pot = self.colour(POTS);
        let leaves = self.colour(LEAVES);
        let leaves2 = self.colour(LEAVES);
        let pot_h = self.r([0.2, 0.45]);
        let pot_r = self.r([0.12, 0.25]);
        self.cylinder(0.0, 0.0, 0.0, pot_h, pot_r * 0.75, pot_r, 12, pot);
        let soil = self.colour(&[[0.25, 0.18, 0.12]]);
        self.cylinder(
            0.0,
            0.0,
            pot_h - 0.03,
            pot_h - 0.02,
            pot_r * 0.95,
            pot_r * 0.95,
            12,
            soil,
        );
        let tall = self.chance(0.5);
        let h = if tall {
            self.r([0.8, 1.6])
        } else {
            self.r([0.3, 0.6])
        };
        if tall {
            let stem = self.colour(&[[0.35, 0.25, 0.15]]);
            self.cylinder(0.0, 0.0, pot_h, pot_h + h * 0.7, 0.02, 0.015, 6, stem);
        }
        let clusters = 4 + self.rng.index(6);
        for i in 0..clusters {
            let a = TAU * i as f32 / clusters as f32 + self.r([0.0, 0.5]);
            let rad = self.r([0.0, 0.6]) * pot_r * if tall { 2.0 } else { 1.3 };
            let y = pot_h
                + h * if tall {
                    self.r([0.45, 0.9])
                } else {
                    self.r([0.2, 0.7])
                };
            let s = self.r([0.1, 0.22]) * if tall { 1.4 } else { 1.0 };
            let m = if i % 2 == 0 { leaves } else { leaves2 };
            let sy = s * self.r([0.5, 1.2]);
            self.blob([rad * a.cos(), y, rad * a.sin()], [s, sy, s], m);
        }
    }

    fn cup(&mut self) {
        let m = self.colour(&[
            [0.95, 0.95, 0.94],
            [0.2, 0.3, 0.6],
            [0.7, 0.2, 0.2],
            [0.3, 0.3, 0.32],
            [0.9, 0.8, 0.5],
        ]);
        let h = self.r([0.07, 0.12]);
        let r = self.r([0.035, 0.05]);
        self.cylinder(0.0, 0.0, 0.0, h, r * 0.85, r, 14, m);
        let inside = self.colour(&[[0.3, 0.2, 0.12], [0.85, 0.85, 0.85]]);
        self.cylinder(
            0.0,
            0.0,
            h - 0.004,
            h + 0.0005,
            r * 0.9,
            r * 0.9,
            14,
            inside,
        );
        // Handle: three small boxes on the +x side.
        let t = 0.008;
        self.cuboid(
            [r - 0.002, h * 0.25, -t / 2.0],
            [r + 0.02, h * 0.25 + t, t / 2.0],
            m,
        );
        self.cuboid(
            [r - 0.002, h * 0.75 - t, -t / 2.0],
            [r + 0.02, h * 0.75, t / 2.0],
            m,
        );
        self.cuboid(
            [r + 0.012, h * 0.25, -t / 2.0],
            [r + 0.02, h * 0.75, t / 2.0],
            m,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seed_gives_the_same_piece_and_every_class_a_plausible_size() {
        for (ci, class) in ObjectClass::ALL.into_iter().enumerate() {
            let mut sizes = Vec::new();
            for k in 0..6u64 {
                let piece = Piece {
                    class,
                    seed: SEED_BASE + 1000 * ci as u64 + k,
                    textures: Vec::new(),
                };
                let a = build(&piece, &mut TextureCache::default());
                let b = build(&piece, &mut TextureCache::default());
                assert_eq!(a.positions, b.positions, "{class:?} {k}");
                assert_eq!(a.triangle_material, b.triangle_material);
                assert!(!a.triangles.is_empty());
                let (lo, hi) = a.bounds();
                assert!(lo[1].abs() < 1e-4, "{class:?}: bottom at {}", lo[1]);
                let size = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
                // Up to 2.6 m tall (the ceiling), 3.3 m long (four 0.7-m seats and two 0.25-m arms).
                assert!(
                    size.iter().all(|s| *s > 0.02)
                        && size[1] < 2.6
                        && size[0].max(size[2]) <= 3.3 + 1e-4,
                    "{class:?}: {size:?}"
                );
                sizes.push(size);
            }
            // Different seeds give different pieces.
            assert!(sizes.windows(2).any(|w| w[0] != w[1]), "{class:?}");
        }
    }
}
