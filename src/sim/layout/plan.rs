//! The floor plan: rooms, their surfaces, doors and walls.

#[allow(unused_imports)]
use super::*;
use crate::core::rng::SimRng;
use crate::sim::classes::Split;

pub(super) const PAINTS: [[f32; 3]; 6] = [
    [0.93, 0.91, 0.86],
    [0.90, 0.86, 0.78],
    [0.80, 0.86, 0.90],
    [0.84, 0.90, 0.80],
    [0.94, 0.90, 0.74],
    [0.88, 0.82, 0.84],
];
pub(super) const FLOOR_COLOURS: [[f32; 3]; 3] =
    [[0.60, 0.45, 0.30], [0.70, 0.68, 0.64], [0.52, 0.38, 0.26]];

/// A random texture among `options`, or the plain `colour` when there is none.
pub(super) fn style_from(
    rng: &mut SimRng,
    options: &[(String, [f64; 2])],
    colour: [f32; 3],
) -> SurfaceStyle {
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

pub(super) fn pick_floor(
    rng: &mut SimRng,
    palette: &TexturePalette,
    kind: RoomKind,
) -> SurfaceStyle {
    let words: &[&str] = match kind {
        RoomKind::Kitchen | RoomKind::Bathroom => &["tile"],
        RoomKind::Hallway => &["wood", "tile", "stone"],
        _ => &["wood"],
    };
    let options = palette.matching("Floor", words);
    let colour = *rng.pick(&FLOOR_COLOURS);
    style_from(rng, &options, colour)
}

pub(super) fn pick_walls(
    rng: &mut SimRng,
    palette: &TexturePalette,
    kind: RoomKind,
) -> SurfaceStyle {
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
pub(super) fn floor_plan(
    seed: u64,
    split: Split,
    palette: &TexturePalette,
    rng: &mut SimRng,
) -> Layout {
    let width = rng.range(8.5, 13.5);
    let top_depth = rng.range(3.6, 4.8);
    let bottom_depth = rng.range(3.4, 4.4);
    let hall_z0 = top_depth;
    let hall_z1 = top_depth + HALLWAY_DEPTH_M;
    let depth = hall_z1 + bottom_depth;

    let mut rooms = top_band(rng, width, top_depth);
    push_bottom_band(rng, &mut rooms, width, hall_z1, depth);
    let hall_index = rooms.len();
    rooms.push((RoomKind::Hallway, Rect::new(0.0, hall_z0, width, hall_z1)));
    let rooms = style_rooms(rng, palette, rooms);
    let doors = hallway_doors(rng, &rooms, hall_index, hall_z0, hall_z1);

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

/// The top band of the plan: living room and kitchen side by side, either order.
fn top_band(rng: &mut SimRng, width: f64, top_depth: f64) -> Vec<(RoomKind, Rect)> {
    let mut rooms: Vec<(RoomKind, Rect)> = Vec::new();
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
    rooms
}

/// Appends the bottom band (`hall_z1` to `depth`): one or two bedrooms and a bathroom, in a random order.
fn push_bottom_band(
    rng: &mut SimRng,
    rooms: &mut Vec<(RoomKind, Rect)>,
    width: f64,
    hall_z1: f64,
    depth: f64,
) {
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
}

/// Turns the room rectangles into rooms: names (bedrooms numbered when there are several) and, in order, a
/// floor and a wall style for each.
fn style_rooms(
    rng: &mut SimRng,
    palette: &TexturePalette,
    rooms: Vec<(RoomKind, Rect)>,
) -> Vec<Room> {
    let mut counts = std::collections::BTreeMap::new();
    let total_bedrooms = rooms
        .iter()
        .filter(|(k, _)| *k == RoomKind::Bedroom)
        .count();
    rooms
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
        .collect()
}

/// One door from each room before `hall_index` to the hallway (between `hall_z0` and `hall_z1`); the living
/// room gets a wide opening.
fn hallway_doors(
    rng: &mut SimRng,
    rooms: &[Room],
    hall_index: usize,
    hall_z0: f64,
    hall_z1: f64,
) -> Vec<Door> {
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
    doors
}

/// Each room's own half of every wall around it, cut at door openings (a lintel stays above each opening).
pub(super) fn build_walls(rooms: &[Room], doors: &[Door]) -> Vec<WallBox> {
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
