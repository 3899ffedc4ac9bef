//! What a layout is made of: rectangles, rooms, doors, wall boxes, placed objects.

use serde::Serialize;

#[allow(unused_imports)]
use super::*;
use crate::sim::classes::{ObjectClass, Split};

/// Floor-to-ceiling height, metres.
pub(crate) const WALL_HEIGHT_M: f64 = 2.6;
/// Each room's walls are this thick on its side of a boundary (so a shared wall is twice this), metres.
pub(crate) const WALL_HALF_THICKNESS_M: f64 = 0.05;
/// Height of door openings, metres.
pub(crate) const DOOR_HEIGHT_M: f64 = 2.1;
/// Depth of the hallway that joins all rooms, metres.
pub(crate) const HALLWAY_DEPTH_M: f64 = 1.3;
/// Space kept free in front of each side of a door, metres.
pub(crate) const DOOR_CLEARANCE_M: f64 = 0.9;
/// Gap kept between pieces of furniture, metres.
pub const FURNITURE_GAP_M: f64 = 0.04;
/// Furniture whose bottom is this high or higher (wall TVs) does not block the robot, metres.
pub(crate) const OVERHEAD_CLEARANCE_M: f64 = 1.5;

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
    pub(crate) fn from_center(cx: f64, cz: f64, sx: f64, sz: f64) -> Self {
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
    pub(crate) fn corners(&self) -> [[f64; 2]; 4] {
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
    /// Index into `Vocabulary::models`.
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
pub(crate) struct TexturePalette {
    pub textures: Vec<(String, String, String, [f64; 2])>,
}

impl TexturePalette {
    pub(super) fn matching(&self, category: &str, words: &[&str]) -> Vec<(String, [f64; 2])> {
        self.textures
            .iter()
            .filter(|(_, name, cat, _)| {
                cat == category && words.iter().any(|w| name.to_lowercase().contains(w))
            })
            .map(|(id, _, _, rep)| (id.clone(), *rep))
            .collect()
    }
}
