//! Seeded apartment layouts: rooms along a hallway, walls with door openings, and furniture placed by room type
//! with simple rules (against walls, in corners, sofa facing a TV, chairs around a table, cups on tables), no
//! overlaps, door fronts kept clear and every room reachable.
//!
//! World frame: x east, y up, z south, metres; the floor is y = 0. A piece of furniture with yaw 0 faces +z
//! (its back toward -z), as in Sweet Home 3D's plan; yaws are quarter turns, so footprints are axis-aligned.

use serde::Serialize;

use super::classes::{ClassModel, ObjectClass, Split, Vocabulary};
use super::walkable::WalkableGrid;
use crate::core::rng::SimRng;

/// Floor-to-ceiling height, metres.
pub const WALL_HEIGHT_M: f64 = 2.6;
/// Each room's walls are this thick on its side of a boundary (so a shared wall is twice this), metres.
pub const WALL_HALF_THICKNESS_M: f64 = 0.05;
/// Height of door openings, metres.
pub const DOOR_HEIGHT_M: f64 = 2.1;
/// Depth of the hallway that joins all rooms, metres.
pub const HALLWAY_DEPTH_M: f64 = 1.3;
/// Space kept free in front of each side of a door, metres.
pub const DOOR_CLEARANCE_M: f64 = 0.9;
/// Gap kept between pieces of furniture, metres.
pub const FURNITURE_GAP_M: f64 = 0.04;
/// Furniture whose bottom is this high or higher (wall TVs) does not block the robot, metres.
pub const OVERHEAD_CLEARANCE_M: f64 = 1.5;

/// An axis-aligned rectangle on the floor: `min`/`max` are (x, z) in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rect {
    pub min: [f64; 2],
    pub max: [f64; 2],
}

impl Rect {
    pub fn new(x0: f64, z0: f64, x1: f64, z1: f64) -> Self {
        Rect {
            min: [x0.min(x1), z0.min(z1)],
            max: [x0.max(x1), z0.max(z1)],
        }
    }
    pub fn from_center(cx: f64, cz: f64, sx: f64, sz: f64) -> Self {
        Rect::new(cx - sx / 2.0, cz - sz / 2.0, cx + sx / 2.0, cz + sz / 2.0)
    }
    pub fn width(&self) -> f64 {
        self.max[0] - self.min[0]
    }
    pub fn depth(&self) -> f64 {
        self.max[1] - self.min[1]
    }
    pub fn center(&self) -> [f64; 2] {
        [
            (self.min[0] + self.max[0]) / 2.0,
            (self.min[1] + self.max[1]) / 2.0,
        ]
    }
    pub fn inflate(&self, by: f64) -> Rect {
        Rect {
            min: [self.min[0] - by, self.min[1] - by],
            max: [self.max[0] + by, self.max[1] + by],
        }
    }
    pub fn intersects(&self, other: &Rect) -> bool {
        self.min[0] < other.max[0]
            && other.min[0] < self.max[0]
            && self.min[1] < other.max[1]
            && other.min[1] < self.max[1]
    }
    pub fn contains_rect(&self, other: &Rect) -> bool {
        other.min[0] >= self.min[0] - 1e-9
            && other.min[1] >= self.min[1] - 1e-9
            && other.max[0] <= self.max[0] + 1e-9
            && other.max[1] <= self.max[1] + 1e-9
    }
    pub fn contains(&self, x: f64, z: f64) -> bool {
        x >= self.min[0] && x <= self.max[0] && z >= self.min[1] && z <= self.max[1]
    }
    /// Corners counter-clockwise seen from above (x east, z south).
    pub fn corners(&self) -> [[f64; 2]; 4] {
        [
            [self.min[0], self.min[1]],
            [self.min[0], self.max[1]],
            [self.max[0], self.max[1]],
            [self.max[0], self.min[1]],
        ]
    }
}

/// Room types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RoomKind {
    LivingRoom,
    Kitchen,
    Bedroom,
    Bathroom,
    Hallway,
}

impl RoomKind {
    pub fn name(self) -> &'static str {
        match self {
            RoomKind::LivingRoom => "living room",
            RoomKind::Kitchen => "kitchen",
            RoomKind::Bedroom => "bedroom",
            RoomKind::Bathroom => "bathroom",
            RoomKind::Hallway => "hallway",
        }
    }
}

/// How a surface looks: a catalogue texture (by id) repeated every `repeat_m`, else a plain colour.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SurfaceStyle {
    pub texture_id: Option<String>,
    pub repeat_m: [f64; 2],
    pub colour: [f32; 3],
}

/// One room.
#[derive(Debug, Clone, Serialize)]
pub struct Room {
    pub kind: RoomKind,
    /// Unique within the scene (`bedroom 2`).
    pub name: String,
    pub rect: Rect,
    pub floor: SurfaceStyle,
    pub walls: SurfaceStyle,
}

/// A door opening through the wall between two rooms (no door leaf).
#[derive(Debug, Clone, Serialize)]
pub struct Door {
    /// The opening's footprint through both rooms' walls.
    pub rect: Rect,
    pub rooms: [usize; 2],
    /// True when the wall runs along x (the opening spans x).
    pub along_x: bool,
}

impl Door {
    /// The area kept free on both sides.
    pub fn clearance(&self) -> Rect {
        if self.along_x {
            Rect::new(
                self.rect.min[0] - 0.1,
                self.rect.min[1] - DOOR_CLEARANCE_M,
                self.rect.max[0] + 0.1,
                self.rect.max[1] + DOOR_CLEARANCE_M,
            )
        } else {
            Rect::new(
                self.rect.min[0] - DOOR_CLEARANCE_M,
                self.rect.min[1] - 0.1,
                self.rect.max[0] + DOOR_CLEARANCE_M,
                self.rect.max[1] + 0.1,
            )
        }
    }
}

/// A solid wall piece: an axis-aligned box, metres.
#[derive(Debug, Clone, Serialize)]
pub struct WallBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
    pub room: usize,
}

/// One placed piece of furniture.
#[derive(Debug, Clone, Serialize)]
pub struct PlacedObject {
    /// Its id in instance images (1-based, in placement order).
    pub instance_id: u16,
    pub class: ObjectClass,
    /// Index into [`Vocabulary::models`].
    #[serde(skip)]
    pub model: usize,
    pub room: usize,
    /// Footprint centre (x, z), metres.
    pub center: [f64; 2],
    /// Height of its bottom above the floor, metres.
    pub elevation_m: f64,
    /// Model-frame size: width (x), height (y), depth (z), metres (the catalogue size times `stretch`).
    pub size_m: [f64; 3],
    /// Per-axis factor (x, y, z) the catalogue model is scaled by; 1 everywhere unless the layout was
    /// generated with a [`LayoutOptions::furniture_stretch`] (training-data augmentation).
    pub stretch: [f64; 3],
    /// Quarter turns about +y (0: facing +z, 1: facing +x, 2: facing -z, 3: facing -x).
    pub yaw_quarters: u8,
    /// The object it stands on, if any.
    pub on: Option<usize>,
}

impl PlacedObject {
    /// Yaw about +y in radians: the front (model +z) points along (sin yaw, 0, cos yaw).
    pub fn yaw_rad(&self) -> f64 {
        self.yaw_quarters as f64 * std::f64::consts::FRAC_PI_2
    }
    /// World-axis footprint.
    pub fn footprint(&self) -> Rect {
        let (sx, sz) = if self.yaw_quarters.is_multiple_of(2) {
            (self.size_m[0], self.size_m[2])
        } else {
            (self.size_m[2], self.size_m[0])
        };
        Rect::from_center(self.center[0], self.center[1], sx, sz)
    }
    /// World-axis 3-D box `(min, max)`.
    pub fn world_box(&self) -> ([f64; 3], [f64; 3]) {
        let f = self.footprint();
        (
            [f.min[0], self.elevation_m, f.min[1]],
            [f.max[0], self.elevation_m + self.size_m[1], f.max[1]],
        )
    }
    pub fn top_m(&self) -> f64 {
        self.elevation_m + self.size_m[1]
    }
}

/// A furnished apartment.
#[derive(Debug, Clone, Serialize)]
pub struct Layout {
    pub seed: u64,
    pub split: Split,
    /// Outer size (x, z), metres.
    pub size_m: [f64; 2],
    pub wall_height_m: f64,
    pub rooms: Vec<Room>,
    pub doors: Vec<Door>,
    pub walls: Vec<WallBox>,
    pub objects: Vec<PlacedObject>,
}

/// Surface looks to choose from: texture ids available (catalogue id, name, category).
#[derive(Debug, Clone, Default)]
pub struct TexturePalette {
    pub textures: Vec<(String, String, String, [f64; 2])>,
}

impl TexturePalette {
    fn matching(&self, category: &str, words: &[&str]) -> Vec<(String, [f64; 2])> {
        self.textures
            .iter()
            .filter(|(_, name, cat, _)| {
                cat == category && words.iter().any(|w| name.to_lowercase().contains(w))
            })
            .map(|(id, _, _, rep)| (id.clone(), *rep))
            .collect()
    }
}

const PAINTS: [[f32; 3]; 6] = [
    [0.93, 0.91, 0.86],
    [0.90, 0.86, 0.78],
    [0.80, 0.86, 0.90],
    [0.84, 0.90, 0.80],
    [0.94, 0.90, 0.74],
    [0.88, 0.82, 0.84],
];
const FLOOR_COLOURS: [[f32; 3]; 3] = [[0.60, 0.45, 0.30], [0.70, 0.68, 0.64], [0.52, 0.38, 0.26]];

/// A random texture among `options`, or the plain `colour` when there is none.
fn style_from(rng: &mut SimRng, options: &[(String, [f64; 2])], colour: [f32; 3]) -> SurfaceStyle {
    if options.is_empty() {
        return SurfaceStyle {
            texture_id: None,
            repeat_m: [1.0, 1.0],
            colour,
        };
    }
    let (id, repeat_m) = rng.pick(options).clone();
    SurfaceStyle {
        texture_id: Some(id),
        repeat_m,
        colour,
    }
}

fn pick_floor(rng: &mut SimRng, palette: &TexturePalette, kind: RoomKind) -> SurfaceStyle {
    let words: &[&str] = match kind {
        RoomKind::Kitchen | RoomKind::Bathroom => &["tile"],
        RoomKind::Hallway => &["wood", "tile", "stone"],
        _ => &["wood"],
    };
    let options = palette.matching("Floor", words);
    let colour = *rng.pick(&FLOOR_COLOURS);
    style_from(rng, &options, colour)
}

fn pick_walls(rng: &mut SimRng, palette: &TexturePalette, kind: RoomKind) -> SurfaceStyle {
    let colour = *rng.pick(&PAINTS);
    let tiled =
        matches!(kind, RoomKind::Bathroom) || (kind == RoomKind::Kitchen && rng.chance(0.4));
    let options = if tiled {
        palette.matching("Wall", &["tile", "marble"])
    } else if rng.chance(0.15) {
        palette.matching("Wall", &["roughcast", "white brick"])
    } else {
        Vec::new()
    };
    style_from(rng, &options, colour)
}

/// Generates the rooms, doors and walls of an apartment (no furniture yet).
fn floor_plan(seed: u64, split: Split, palette: &TexturePalette, rng: &mut SimRng) -> Layout {
    let width = rng.range(8.5, 13.5);
    let top_depth = rng.range(3.6, 4.8);
    let bottom_depth = rng.range(3.4, 4.4);
    let hall_z0 = top_depth;
    let hall_z1 = top_depth + HALLWAY_DEPTH_M;
    let depth = hall_z1 + bottom_depth;

    let mut rooms: Vec<(RoomKind, Rect)> = Vec::new();
    // Top band: living room and kitchen, either order.
    let split_x = width * rng.range(0.55, 0.65);
    if rng.chance(0.5) {
        rooms.push((
            RoomKind::LivingRoom,
            Rect::new(0.0, 0.0, split_x, top_depth),
        ));
        rooms.push((RoomKind::Kitchen, Rect::new(split_x, 0.0, width, top_depth)));
    } else {
        rooms.push((
            RoomKind::Kitchen,
            Rect::new(0.0, 0.0, width - split_x, top_depth),
        ));
        rooms.push((
            RoomKind::LivingRoom,
            Rect::new(width - split_x, 0.0, width, top_depth),
        ));
    }
    // Bottom band: one or two bedrooms and a bathroom.
    let bath_width = rng.range(2.3, 2.9);
    let mut bottom: Vec<RoomKind> = if width >= 11.0 {
        vec![RoomKind::Bedroom, RoomKind::Bathroom, RoomKind::Bedroom]
    } else {
        vec![RoomKind::Bedroom, RoomKind::Bathroom]
    };
    if rng.chance(0.5) {
        bottom.reverse();
    }
    let bedrooms = bottom.iter().filter(|k| **k == RoomKind::Bedroom).count() as f64;
    let bed_width = (width - bath_width) / bedrooms;
    let mut x = 0.0;
    for kind in &bottom {
        let w = if *kind == RoomKind::Bathroom {
            bath_width
        } else {
            bed_width
        };
        rooms.push((*kind, Rect::new(x, hall_z1, x + w, depth)));
        x += w;
    }
    let hall_index = rooms.len();
    rooms.push((RoomKind::Hallway, Rect::new(0.0, hall_z0, width, hall_z1)));

    let mut counts = std::collections::BTreeMap::new();
    let total_bedrooms = rooms
        .iter()
        .filter(|(k, _)| *k == RoomKind::Bedroom)
        .count();
    let rooms: Vec<Room> = rooms
        .into_iter()
        .map(|(kind, rect)| {
            let n = counts.entry(kind.name()).or_insert(0);
            *n += 1;
            let name = if kind == RoomKind::Bedroom && total_bedrooms > 1 {
                format!("{} {}", kind.name(), n)
            } else {
                kind.name().to_string()
            };
            Room {
                kind,
                name,
                rect,
                floor: pick_floor(rng, palette, kind),
                walls: pick_walls(rng, palette, kind),
            }
        })
        .collect();

    // One door from each room to the hallway; the living room gets a wide opening.
    let t = WALL_HALF_THICKNESS_M;
    let mut doors = Vec::new();
    for (i, room) in rooms.iter().enumerate().take(hall_index) {
        let door_width = if room.kind == RoomKind::LivingRoom {
            rng.range(1.2, 1.6)
        } else {
            0.9
        };
        let margin = 0.35 + door_width / 2.0;
        let cx = rng.range(room.rect.min[0] + margin, room.rect.max[0] - margin);
        let wall_z = if room.rect.max[1] <= hall_z0 + 1e-9 {
            hall_z0
        } else {
            hall_z1
        };
        doors.push(Door {
            rect: Rect::new(
                cx - door_width / 2.0,
                wall_z - t,
                cx + door_width / 2.0,
                wall_z + t,
            ),
            rooms: [i, hall_index],
            along_x: true,
        });
    }

    let walls = build_walls(&rooms, &doors);
    Layout {
        seed,
        split,
        size_m: [width, depth],
        wall_height_m: WALL_HEIGHT_M,
        rooms,
        doors,
        walls,
        objects: Vec::new(),
    }
}

/// Each room's own half of every wall around it, cut at door openings (a lintel stays above each opening).
fn build_walls(rooms: &[Room], doors: &[Door]) -> Vec<WallBox> {
    let t = WALL_HALF_THICKNESS_M;
    let h = WALL_HEIGHT_M;
    let mut walls = Vec::new();
    for (ri, room) in rooms.iter().enumerate() {
        let r = room.rect;
        // (along_x, fixed coordinate, span start, span end, inward offset sign)
        let sides = [
            (true, r.min[1], r.min[0], r.max[0], 1.0),
            (true, r.max[1], r.min[0], r.max[0], -1.0),
            (false, r.min[0], r.min[1], r.max[1], 1.0),
            (false, r.max[0], r.min[1], r.max[1], -1.0),
        ];
        for (along_x, fixed, a, b, sign) in sides {
            let mut gaps: Vec<(f64, f64)> = doors
                .iter()
                .filter(|d| d.rooms.contains(&ri) && d.along_x == along_x)
                .filter(|d| {
                    let (lo, hi) = if along_x {
                        (d.rect.min[1], d.rect.max[1])
                    } else {
                        (d.rect.min[0], d.rect.max[0])
                    };
                    fixed >= lo - 1e-9 && fixed <= hi + 1e-9
                })
                .map(|d| {
                    if along_x {
                        (d.rect.min[0], d.rect.max[0])
                    } else {
                        (d.rect.min[1], d.rect.max[1])
                    }
                })
                .collect();
            gaps.sort_by(|p, q| p.0.total_cmp(&q.0));
            let (t0, t1) = if sign > 0.0 {
                (fixed, fixed + t)
            } else {
                (fixed - t, fixed)
            };
            let mut push = |s0: f64, s1: f64, y0: f64, y1: f64| {
                if s1 - s0 < 1e-6 {
                    return;
                }
                let (min, max) = if along_x {
                    ([s0, y0, t0], [s1, y1, t1])
                } else {
                    ([t0, y0, s0], [t1, y1, s1])
                };
                walls.push(WallBox { min, max, room: ri });
            };
            let mut start = a;
            for (g0, g1) in gaps {
                push(start, g0, 0.0, h);
                push(g0, g1, DOOR_HEIGHT_M, h);
                start = g1;
            }
            push(start, b, 0.0, h);
        }
    }
    walls
}

/// Which wall of a room: 0 north (min z), 1 south (max z), 2 west (min x), 3 east (max x).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    North,
    South,
    West,
    East,
}

const SIDES: [Side; 4] = [Side::North, Side::South, Side::West, Side::East];

impl Side {
    /// Quarter turns that put an object's back against this wall.
    fn yaw_quarters(self) -> u8 {
        match self {
            Side::North => 0,
            Side::West => 1,
            Side::South => 2,
            Side::East => 3,
        }
    }
    fn opposite(self) -> Side {
        match self {
            Side::North => Side::South,
            Side::South => Side::North,
            Side::West => Side::East,
            Side::East => Side::West,
        }
    }
    fn along_x(self) -> bool {
        matches!(self, Side::North | Side::South)
    }
}

/// Where a piece goes.
#[derive(Debug, Clone, Copy)]
enum Spot {
    /// Back against a wall, anywhere along it (`None`: any wall).
    Wall(Option<Side>),
    /// Back against a wall, at one end of it.
    Corner,
    /// Free-standing near the room centre.
    Middle,
    /// Back against a wall at a given along-wall coordinate (TV stand facing the sofa).
    WallAt(Side, f64),
    /// In front of another piece (coffee table before the sofa), `gap` metres from its front.
    InFront(usize, f64),
    /// Beside another piece, against the same wall (nightstand by the bed).
    Beside(usize),
    /// On top of another piece.
    OnTop(usize),
    /// Around a table, facing it.
    AroundTable(usize),
}

struct Placer<'a> {
    vocab: &'a Vocabulary,
    split: Split,
    layout: Layout,
    rng: SimRng,
    /// Draws the furniture stretches (its own stream: with no stretch the layout stream is untouched).
    stretch_rng: SimRng,
    options: LayoutOptions,
}

impl Placer<'_> {
    fn interior(&self, room: usize) -> Rect {
        self.layout.rooms[room]
            .rect
            .inflate(-(WALL_HALF_THICKNESS_M + 0.02))
    }

    /// Models of a class in the scene's split. Sinks are matched to the room: kitchen sinks in kitchens,
    /// washbasins and vanities in bathrooms (by catalogue category), when the split has such models.
    fn candidates(&self, room: usize, class: ObjectClass) -> Vec<(usize, &ClassModel)> {
        let mut all: Vec<(usize, &ClassModel)> = self
            .vocab
            .models
            .iter()
            .enumerate()
            .filter(|(_, m)| m.class == class && m.split == self.split)
            .collect();
        all.truncate(models_kept(all.len(), self.options.model_share));
        let wanted = match (class, self.layout.rooms[room].kind) {
            (ObjectClass::Sink, RoomKind::Kitchen) => "kitchen",
            (ObjectClass::Sink, RoomKind::Bathroom) => "bathroom",
            _ => return all,
        };
        let matching: Vec<(usize, &ClassModel)> = all
            .iter()
            .copied()
            .filter(|(_, m)| m.entry.category.to_lowercase() == wanted)
            .collect();
        if matching.is_empty() {
            all
        } else {
            matching
        }
    }

    /// Footprint size (x, z) of a model at a yaw.
    fn oriented(size: [f64; 3], quarters: u8) -> (f64, f64) {
        if quarters.is_multiple_of(2) {
            (size[0], size[2])
        } else {
            (size[2], size[0])
        }
    }

    /// True when `rect` is free: inside the room, off door fronts, apart from other floor pieces (or, for
    /// pieces on a support, apart from the other pieces on it).
    fn fits(&self, room: usize, rect: &Rect, on: Option<usize>) -> bool {
        let inside = match on {
            Some(p) => self.layout.objects[p]
                .footprint()
                .inflate(1e-6)
                .contains_rect(rect),
            None => self.interior(room).contains_rect(rect),
        };
        if !inside {
            return false;
        }
        if on.is_none()
            && self
                .layout
                .doors
                .iter()
                .any(|d| d.clearance().intersects(rect))
        {
            return false;
        }
        self.layout
            .objects
            .iter()
            .filter(|o| o.on == on && o.room == room)
            .all(|o| !o.footprint().inflate(FURNITURE_GAP_M).intersects(rect))
    }

    /// Per-axis factors for the next model tried: each log-uniform in `[1/s, s]` for
    /// `s = options.furniture_stretch`; exactly 1 (and no draw) when `s` is 1.
    fn draw_stretch(&mut self) -> [f64; 3] {
        let s = self.options.furniture_stretch;
        if s <= 1.0 {
            return [1.0; 3];
        }
        let ln = s.ln();
        std::array::from_fn(|_| self.stretch_rng.range(-ln, ln).exp())
    }

    /// Tries to place one piece of `class`; returns its index in `layout.objects`.
    fn place(&mut self, room: usize, class: ObjectClass, spot: Spot) -> Option<usize> {
        let mut pool: Vec<(usize, [f64; 3], f64)> = self
            .candidates(room, class)
            .into_iter()
            .map(|(i, m)| {
                let e = &m.entry;
                (
                    i,
                    [e.width_cm / 100.0, e.height_cm / 100.0, e.depth_cm / 100.0],
                    e.elevation_cm / 100.0,
                )
            })
            .collect();
        if pool.is_empty() {
            return None;
        }
        self.rng.shuffle(&mut pool);
        for (model, catalogue_size, elevation) in pool.into_iter().take(6) {
            let stretch = self.draw_stretch();
            let size: [f64; 3] = std::array::from_fn(|k| catalogue_size[k] * stretch[k]);
            for _ in 0..12 {
                let Some((center, quarters, elev, on)) = self.propose(room, size, elevation, spot)
                else {
                    continue;
                };
                let (sx, sz) = Self::oriented(size, quarters);
                let rect = Rect::from_center(center[0], center[1], sx, sz);
                if !self.fits(room, &rect, on) {
                    continue;
                }
                let object = PlacedObject {
                    instance_id: (self.layout.objects.len() + 1) as u16,
                    class,
                    model,
                    room,
                    center,
                    elevation_m: elev,
                    size_m: size,
                    stretch,
                    yaw_quarters: quarters,
                    on,
                };
                self.layout.objects.push(object);
                let blocks = on.is_none() && elev < OVERHEAD_CLEARANCE_M;
                if blocks
                    && !WalkableGrid::from_layout(&self.layout).all_rooms_reachable(&self.layout)
                {
                    self.layout.objects.pop();
                    continue;
                }
                return Some(self.layout.objects.len() - 1);
            }
        }
        None
    }

    /// A candidate (centre, yaw, elevation, support) for a spot, or None if the spot is impossible.
    fn propose(
        &mut self,
        room: usize,
        size: [f64; 3],
        elevation: f64,
        spot: Spot,
    ) -> Option<([f64; 2], u8, f64, Option<usize>)> {
        let inner = self.interior(room);
        let against = |side: Side, along: Option<f64>, rng: &mut SimRng| {
            let q = side.yaw_quarters();
            let (sx, sz) = Self::oriented(size, q);
            let (lo, hi, half) = if side.along_x() {
                (inner.min[0], inner.max[0], sx / 2.0)
            } else {
                (inner.min[1], inner.max[1], sz / 2.0)
            };
            if hi - lo < 2.0 * half {
                return None;
            }
            let s = match along {
                Some(v) => v.clamp(lo + half, hi - half),
                None => rng.range(lo + half, hi - half),
            };
            let c = match side {
                Side::North => [s, inner.min[1] + sz / 2.0],
                Side::South => [s, inner.max[1] - sz / 2.0],
                Side::West => [inner.min[0] + sx / 2.0, s],
                Side::East => [inner.max[0] - sx / 2.0, s],
            };
            Some((c, q))
        };
        match spot {
            Spot::Wall(side) => {
                let side = side.unwrap_or(*self.rng.pick(&SIDES));
                let (c, q) = against(side, None, &mut self.rng)?;
                Some((c, q, elevation, None))
            }
            Spot::WallAt(side, along) => {
                let (c, q) = against(side, Some(along), &mut self.rng)?;
                Some((c, q, elevation, None))
            }
            Spot::Corner => {
                let side = *self.rng.pick(&SIDES);
                let end = if self.rng.chance(0.5) { -1e9 } else { 1e9 };
                let (c, q) = against(side, Some(end), &mut self.rng)?;
                Some((c, q, elevation, None))
            }
            Spot::Middle => {
                let q = self.rng.index(2) as u8;
                let (sx, sz) = Self::oriented(size, q);
                let c = inner.center();
                let jx = (inner.width() - sx).max(0.0) * 0.2;
                let jz = (inner.depth() - sz).max(0.0) * 0.2;
                Some((
                    [
                        c[0] + self.rng.range(-jx, jx + 1e-9),
                        c[1] + self.rng.range(-jz, jz + 1e-9),
                    ],
                    q,
                    elevation,
                    None,
                ))
            }
            Spot::InFront(parent, gap) => {
                let p = &self.layout.objects[parent];
                let (q, yaw) = (p.yaw_quarters, p.yaw_rad());
                let d = p.size_m[2] / 2.0 + gap + size[2] / 2.0;
                Some((
                    [p.center[0] + d * yaw.sin(), p.center[1] + d * yaw.cos()],
                    q,
                    elevation,
                    None,
                ))
            }
            Spot::Beside(parent) => {
                let p = &self.layout.objects[parent];
                let (q, yaw) = (p.yaw_quarters, p.yaw_rad());
                let (front, right) = ([yaw.sin(), yaw.cos()], [yaw.cos(), -yaw.sin()]);
                let sign = if self.rng.chance(0.5) { -1.0 } else { 1.0 };
                // Backs flush (against the same wall), side by side.
                let forward = size[2] / 2.0 - p.size_m[2] / 2.0;
                let lateral = sign * (p.size_m[0] / 2.0 + size[0] / 2.0 + 2.0 * FURNITURE_GAP_M);
                let c = [
                    p.center[0] + forward * front[0] + lateral * right[0],
                    p.center[1] + forward * front[1] + lateral * right[1],
                ];
                Some((c, q, elevation, None))
            }
            Spot::OnTop(parent) => {
                let p = self.layout.objects[parent].clone();
                let q = self.rng.index(4) as u8;
                let (sx, sz) = Self::oriented(size, q);
                let f = p.footprint().inflate(-0.03);
                if f.width() < sx || f.depth() < sz {
                    return None;
                }
                let c = [
                    self.rng
                        .range(f.min[0] + sx / 2.0, f.max[0] - sx / 2.0 + 1e-9),
                    self.rng
                        .range(f.min[1] + sz / 2.0, f.max[1] - sz / 2.0 + 1e-9),
                ];
                // A TV on a stand faces where the stand faces.
                let q = if p.class == ObjectClass::TvStand {
                    p.yaw_quarters
                } else {
                    q
                };
                let c = if p.class == ObjectClass::TvStand {
                    p.center
                } else {
                    c
                };
                Some((c, q, p.top_m(), Some(parent)))
            }
            Spot::AroundTable(table) => {
                let t = self.layout.objects[table].clone();
                let f = t.footprint();
                let side = *self.rng.pick(&SIDES);
                // The chair's back points away from the table: it faces the table.
                let q = side.opposite().yaw_quarters();
                let (sx, sz) = Self::oriented(size, q);
                let c = match side {
                    Side::North => [
                        self.rng
                            .range(f.min[0] + sx / 2.0, f.max[0] - sx / 2.0 + 1e-9),
                        f.min[1] - sz / 2.0 - 0.05,
                    ],
                    Side::South => [
                        self.rng
                            .range(f.min[0] + sx / 2.0, f.max[0] - sx / 2.0 + 1e-9),
                        f.max[1] + sz / 2.0 + 0.05,
                    ],
                    Side::West => [
                        f.min[0] - sx / 2.0 - 0.05,
                        self.rng
                            .range(f.min[1] + sz / 2.0, f.max[1] - sz / 2.0 + 1e-9),
                    ],
                    Side::East => [
                        f.max[0] + sx / 2.0 + 0.05,
                        self.rng
                            .range(f.min[1] + sz / 2.0, f.max[1] - sz / 2.0 + 1e-9),
                    ],
                };
                Some((c, q, elevation, None))
            }
        }
    }

    /// Walls of a room that have a door.
    fn door_sides(&self, room: usize) -> Vec<Side> {
        let r = self.layout.rooms[room].rect;
        let mut sides = Vec::new();
        for d in self.layout.doors.iter().filter(|d| d.rooms.contains(&room)) {
            let c = d.rect.center();
            if d.along_x {
                sides.push(if (c[1] - r.min[1]).abs() < (c[1] - r.max[1]).abs() {
                    Side::North
                } else {
                    Side::South
                });
            } else {
                sides.push(if (c[0] - r.min[0]).abs() < (c[0] - r.max[0]).abs() {
                    Side::West
                } else {
                    Side::East
                });
            }
        }
        sides
    }

    fn side_of(&self, object: usize) -> Side {
        match self.layout.objects[object].yaw_quarters {
            0 => Side::North,
            1 => Side::West,
            2 => Side::South,
            _ => Side::East,
        }
    }

    fn along_of(&self, object: usize) -> f64 {
        let o = &self.layout.objects[object];
        if self.side_of(object).along_x() {
            o.center[0]
        } else {
            o.center[1]
        }
    }

    fn furnish(&mut self, room: usize) {
        use ObjectClass::*;
        let kind = self.layout.rooms[room].kind;
        match kind {
            RoomKind::LivingRoom => {
                // Sofa and TV face each other across the room, on the walls without the door if possible.
                let doors = self.door_sides(room);
                let mut sides: Vec<Side> = SIDES
                    .iter()
                    .copied()
                    .filter(|s| !doors.contains(s) && !doors.contains(&s.opposite()))
                    .collect();
                self.rng.shuffle(&mut sides);
                let rest: Vec<Side> = SIDES
                    .iter()
                    .copied()
                    .filter(|s| !sides.contains(s))
                    .collect();
                sides.extend(rest);
                let couch = sides
                    .iter()
                    .find_map(|&side| self.place(room, Couch, Spot::Wall(Some(side))));
                if let Some(couch) = couch {
                    let side = self.side_of(couch).opposite();
                    let along = self.along_of(couch);
                    let tv = match self.place(room, TvStand, Spot::WallAt(side, along)) {
                        Some(stand) => self.place(room, Tv, Spot::OnTop(stand)),
                        None => None,
                    };
                    if tv.is_none() {
                        self.place(room, Tv, Spot::WallAt(side, along));
                    }
                    if self.rng.chance(0.8) {
                        if let Some(table) =
                            self.place(room, CoffeeTable, Spot::InFront(couch, 0.35))
                        {
                            if self.rng.chance(0.7) {
                                self.place(room, Cup, Spot::OnTop(table));
                            }
                        }
                    }
                    if self.rng.chance(0.6) {
                        self.place(room, Lamp, Spot::Beside(couch));
                    }
                }
                if self.rng.chance(0.7) {
                    self.place(room, Chair, Spot::Corner);
                }
                for _ in 0..1 + self.rng.index(2) {
                    self.place(room, PottedPlant, Spot::Corner);
                }
                if self.rng.chance(0.6) {
                    self.place(room, Bookshelf, Spot::Wall(None));
                }
            }
            RoomKind::Kitchen => {
                self.place(room, Refrigerator, Spot::Corner);
                self.place(room, Oven, Spot::Wall(None));
                if self.rng.chance(0.8) {
                    self.place(room, Sink, Spot::Wall(None));
                }
                for _ in 0..1 + self.rng.index(2) {
                    self.place(room, KitchenCabinet, Spot::Wall(None));
                }
                if let Some(table) = self.place(room, DiningTable, Spot::Middle) {
                    for _ in 0..2 + self.rng.index(3) {
                        self.place(room, Chair, Spot::AroundTable(table));
                    }
                    if self.rng.chance(0.8) {
                        self.place(room, Cup, Spot::OnTop(table));
                    }
                }
                if self.rng.chance(0.5) {
                    self.place(room, PottedPlant, Spot::Corner);
                }
            }
            RoomKind::Bedroom => {
                if let Some(bed) = self.place(room, Bed, Spot::Wall(None)) {
                    if self.rng.chance(0.8) {
                        if let Some(stand) = self.place(room, Nightstand, Spot::Beside(bed)) {
                            if self.rng.chance(0.7) {
                                self.place(room, Lamp, Spot::OnTop(stand));
                            }
                        }
                    }
                }
                if self.rng.chance(0.7) {
                    self.place(room, Wardrobe, Spot::Wall(None));
                }
                if self.rng.chance(0.4) {
                    if let Some(desk) = self.place(room, Desk, Spot::Wall(None)) {
                        self.place(room, Chair, Spot::InFront(desk, 0.05));
                    }
                }
                if self.rng.chance(0.5) {
                    self.place(room, PottedPlant, Spot::Corner);
                }
                if self.rng.chance(0.25) {
                    self.place(room, Tv, Spot::Wall(None));
                }
            }
            RoomKind::Bathroom => {
                self.place(room, Toilet, Spot::Wall(None));
                self.place(room, Sink, Spot::Wall(None));
                if self.rng.chance(0.8) {
                    self.place(room, Bathtub, Spot::Corner);
                }
                if self.rng.chance(0.2) {
                    self.place(room, PottedPlant, Spot::Corner);
                }
            }
            RoomKind::Hallway => {
                if self.rng.chance(0.6) {
                    let end = if self.rng.chance(0.5) {
                        Side::West
                    } else {
                        Side::East
                    };
                    self.place(room, PottedPlant, Spot::Wall(Some(end)));
                }
            }
        }
    }
}

/// Variations of [`generate`] beyond the seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LayoutOptions {
    /// Largest per-axis scale factor of a piece of furniture against its catalogue size: each of width,
    /// height and depth is scaled by a factor drawn log-uniformly in `[1/s, s]` (its own random stream). 1:
    /// catalogue sizes (the default, and what evaluation scenes use); > 1 (up to [`MAX_FURNITURE_STRETCH`])
    /// gives training data models of other proportions than the catalogue's.
    pub furniture_stretch: f64,
    /// Share of each class's models of the split that scenes draw from, in (0, 1]: the first
    /// `max(1, ⌈share · n⌉)` of the class's `n` models in catalogue order (1: all of them, the default and what
    /// evaluation scenes use). An ablation of training data: how held-out accuracy grows with the number of
    /// distinct models per class.
    pub model_share: f64,
}

impl Default for LayoutOptions {
    fn default() -> Self {
        Self {
            furniture_stretch: 1.0,
            model_share: 1.0,
        }
    }
}

/// The number of a class's `n` models that scenes draw from with [`LayoutOptions::model_share`] `share`:
/// `max(1, ⌈share · n⌉)`, at most `n`.
pub fn models_kept(n: usize, share: f64) -> usize {
    if n == 0 {
        return 0;
    }
    ((share * n as f64).ceil() as usize).clamp(1, n)
}

/// The largest [`LayoutOptions::furniture_stretch`] accepted.
pub const MAX_FURNITURE_STRETCH: f64 = 2.0;

/// Stream of [`SimRng`] the furniture stretches are drawn from.
const STRETCH_STREAM: u64 = 3;

/// Generates a furnished apartment for `seed` with models of `split`. Pieces that fit nowhere are left out;
/// the same inputs give the same layout. With default `options` every model keeps its catalogue size.
pub fn generate(
    seed: u64,
    split: Split,
    vocab: &Vocabulary,
    palette: &TexturePalette,
    options: &LayoutOptions,
) -> Layout {
    let mut rng = SimRng::new(seed, 1);
    let layout = floor_plan(seed, split, palette, &mut rng);
    let mut placer = Placer {
        vocab,
        split,
        layout,
        rng,
        stretch_rng: SimRng::new(seed, STRETCH_STREAM),
        options: *options,
    };
    for room in 0..placer.layout.rooms.len() {
        placer.furnish(room);
    }
    placer.layout
}
