//! Furnishing the rooms: where each piece of furniture may stand, and placing it.

#[allow(unused_imports)]
use super::*;
use crate::core::rng::SimRng;
use crate::sim::classes::{ClassModel, ObjectClass, Split, Vocabulary};
use crate::sim::walkable::WalkableGrid;

/// Which wall of a room: 0 north (min z), 1 south (max z), 2 west (min x), 3 east (max x).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Side {
    North,
    South,
    West,
    East,
}

pub(super) const SIDES: [Side; 4] = [Side::North, Side::South, Side::West, Side::East];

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
pub(super) enum Spot {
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

pub(super) struct Placer<'a> {
    pub(super) vocab: &'a Vocabulary,
    pub(super) split: Split,
    pub(super) layout: Layout,
    pub(super) rng: SimRng,
    /// Draws the furniture stretches (its own stream: with no stretch the layout stream is untouched).
    pub(super) stretch_rng: SimRng,
    pub(super) options: LayoutOptions,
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
        match spot {
            Spot::Wall(side) => {
                let side = side.unwrap_or(*self.rng.pick(&SIDES));
                let (c, q) = Self::against(&inner, size, side, None, &mut self.rng)?;
                Some((c, q, elevation, None))
            }
            Spot::WallAt(side, along) => {
                let (c, q) = Self::against(&inner, size, side, Some(along), &mut self.rng)?;
                Some((c, q, elevation, None))
            }
            Spot::Corner => {
                let side = *self.rng.pick(&SIDES);
                let end = if self.rng.chance(0.5) { -1e9 } else { 1e9 };
                let (c, q) = Self::against(&inner, size, side, Some(end), &mut self.rng)?;
                Some((c, q, elevation, None))
            }
            Spot::Middle => {
                let (c, q) = self.propose_middle(&inner, size);
                Some((c, q, elevation, None))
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
                let (c, q) = self.propose_beside(size, parent);
                Some((c, q, elevation, None))
            }
            Spot::OnTop(parent) => self.propose_on_top(size, parent),
            Spot::AroundTable(table) => {
                let (c, q) = self.propose_around_table(size, table);
                Some((c, q, elevation, None))
            }
        }
    }

    /// Centre and yaw with the back against `side` of `inner`, at `along` (clamped) or a random along-wall
    /// coordinate; None when the wall is too short.
    fn against(
        inner: &Rect,
        size: [f64; 3],
        side: Side,
        along: Option<f64>,
        rng: &mut SimRng,
    ) -> Option<([f64; 2], u8)> {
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
    }

    /// Centre and yaw for a free-standing piece: a random quarter turn, jittered around the centre of `inner`.
    fn propose_middle(&mut self, inner: &Rect, size: [f64; 3]) -> ([f64; 2], u8) {
        let q = self.rng.index(2) as u8;
        let (sx, sz) = Self::oriented(size, q);
        let c = inner.center();
        let jx = (inner.width() - sx).max(0.0) * 0.2;
        let jz = (inner.depth() - sz).max(0.0) * 0.2;
        (
            [
                c[0] + self.rng.range(-jx, jx + 1e-9),
                c[1] + self.rng.range(-jz, jz + 1e-9),
            ],
            q,
        )
    }

    /// Centre and yaw beside `parent` on a random side, backs flush against the same wall.
    fn propose_beside(&mut self, size: [f64; 3], parent: usize) -> ([f64; 2], u8) {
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
        (c, q)
    }

    /// A candidate on top of `parent` (a TV on a stand takes the stand's centre and yaw), or None when the piece
    /// is larger than the top.
    fn propose_on_top(
        &mut self,
        size: [f64; 3],
        parent: usize,
    ) -> Option<([f64; 2], u8, f64, Option<usize>)> {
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

    /// Centre and yaw of a chair at a random side of `table`, facing it.
    fn propose_around_table(&mut self, size: [f64; 3], table: usize) -> ([f64; 2], u8) {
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
        (c, q)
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

    pub(super) fn furnish(&mut self, room: usize) {
        let kind = self.layout.rooms[room].kind;
        match kind {
            RoomKind::LivingRoom => self.furnish_living_room(room),
            RoomKind::Kitchen => self.furnish_kitchen(room),
            RoomKind::Bedroom => self.furnish_bedroom(room),
            RoomKind::Bathroom => self.furnish_bathroom(room),
            RoomKind::Hallway => self.furnish_hallway(room),
        }
    }

    /// Walls to try for the sofa: those facing no door (and opposite none) shuffled, then the others.
    fn couch_sides(&mut self, room: usize) -> Vec<Side> {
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
        sides
    }

    /// Living room: sofa and TV facing each other (with coffee table, cup and lamp), chair, plants, bookshelf.
    fn furnish_living_room(&mut self, room: usize) {
        use ObjectClass::*;
        // Sofa and TV face each other across the room, on the walls without the door if possible.
        let sides = self.couch_sides(room);
        let couch = sides
            .iter()
            .find_map(|&side| self.place(room, Couch, Spot::Wall(Some(side))));
        if let Some(couch) = couch {
            self.furnish_around_couch(room, couch);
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

    /// The pieces that go with a placed sofa: TV (on a stand if one fits) opposite, coffee table with a cup in
    /// front, lamp beside.
    fn furnish_around_couch(&mut self, room: usize, couch: usize) {
        use ObjectClass::*;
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
            if let Some(table) = self.place(room, CoffeeTable, Spot::InFront(couch, 0.35)) {
                if self.rng.chance(0.7) {
                    self.place(room, Cup, Spot::OnTop(table));
                }
            }
        }
        if self.rng.chance(0.6) {
            self.place(room, Lamp, Spot::Beside(couch));
        }
    }

    /// Kitchen: fridge, oven, sink, cabinets, a dining table with chairs and a cup, maybe a plant.
    fn furnish_kitchen(&mut self, room: usize) {
        use ObjectClass::*;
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

    /// Bedroom: bed with nightstand and lamp, wardrobe, desk with chair, plant, TV (each but the bed maybe).
    fn furnish_bedroom(&mut self, room: usize) {
        use ObjectClass::*;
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

    /// Bathroom: toilet, sink, maybe a bathtub and a plant.
    fn furnish_bathroom(&mut self, room: usize) {
        use ObjectClass::*;
        self.place(room, Toilet, Spot::Wall(None));
        self.place(room, Sink, Spot::Wall(None));
        if self.rng.chance(0.8) {
            self.place(room, Bathtub, Spot::Corner);
        }
        if self.rng.chance(0.2) {
            self.place(room, PottedPlant, Spot::Corner);
        }
    }

    /// Hallway: maybe a plant at one end.
    fn furnish_hallway(&mut self, room: usize) {
        use ObjectClass::*;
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
