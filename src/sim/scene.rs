//! Runs a simulation end to end and writes its files: the `lernr-trajectory/1` folder (RGB, depth and
//! instance PNGs), `scene.json` (ground truth) and `scene.png` (top-down picture).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::core::error::{Error, Result};
use crate::core::geometry::{Intrinsics, Pose};
use crate::core::trajectory::{RgbdFrame, TrajectoryWriter};

use super::catalog::AssetLibrary;
use super::classes::{ObjectClass, Split, Vocabulary};
use super::layout::{generate, Layout, LayoutOptions, Rect, TexturePalette, MAX_FURNITURE_STRETCH};
use super::mesh::TextureCache;
use super::raster::{render, RenderedFrame, World, ID_CEILING, ID_FLOOR, ID_NONE, ID_WALL};
use super::walk::{exploration_walk, AgentState, WalkConfig};
use super::walkable::WalkableGrid;
use super::world::{build_world, MeshCache};

/// The format tag of `scene.json`.
pub const SCENE_FORMAT: &str = "lernr-scene/1";
/// Depth range of the simulated sensor, metres (Habitat's default).
pub const DEFAULT_MAX_DEPTH_M: f32 = 10.0;
/// Depth PNG units per metre.
pub const DEPTH_SCALE: f64 = 1000.0;

/// What to simulate.
#[derive(Debug, Clone, Copy)]
pub struct SimConfig {
    pub seed: u64,
    pub split: Split,
    pub walk: WalkConfig,
    /// Square image side, pixels (90° horizontal field of view).
    pub size_px: u32,
    pub max_depth_m: f32,
    /// Layout variations (default: catalogue-sized furniture).
    pub layout: LayoutOptions,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            split: Split::Train,
            walk: WalkConfig::default(),
            size_px: 128,
            max_depth_m: DEFAULT_MAX_DEPTH_M,
            layout: LayoutOptions::default(),
        }
    }
}

impl SimConfig {
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::square_90deg(self.size_px)
    }

    pub fn validate(&self) -> Result<()> {
        if self.size_px < 8 || self.size_px > 2048 {
            return Err(Error::Config(format!(
                "image size must be 8..=2048 px, got {}",
                self.size_px
            )));
        }
        if self.walk.frames == 0 {
            return Err(Error::Config(
                "a simulation needs at least one frame".into(),
            ));
        }
        if !(self.max_depth_m > 0.0 && self.max_depth_m.is_finite()) {
            return Err(Error::Config(format!(
                "max depth must be > 0 m, got {}",
                self.max_depth_m
            )));
        }
        if !(self.walk.step_m > 0.0 && self.walk.turn_deg > 0.0 && self.walk.turn_deg <= 180.0) {
            return Err(Error::Config(
                "step must be > 0 m and turn in (0, 180] degrees".into(),
            ));
        }
        let stretch = self.layout.furniture_stretch;
        if !(1.0..=MAX_FURNITURE_STRETCH).contains(&stretch) {
            return Err(Error::Config(format!(
                "furniture stretch must be in [1, {MAX_FURNITURE_STRETCH}] (1: catalogue sizes), got {stretch}"
            )));
        }
        let share = self.layout.model_share;
        if !(share > 0.0 && share <= 1.0) {
            return Err(Error::Config(format!(
                "the share of each class's models must be in (0, 1] (1: all of them), got {share}"
            )));
        }
        Ok(())
    }
}

/// A prepared simulation: layout, navigable grid, walk and renderable world.
pub struct Simulation {
    pub config: SimConfig,
    pub vocabulary: Vocabulary,
    pub layout: Layout,
    pub grid: WalkableGrid,
    pub states: Vec<AgentState>,
    pub world: World,
    /// Catalogue textures used on floors and walls: (id, name, creator, licence).
    pub texture_credits: Vec<[String; 4]>,
}

impl Simulation {
    /// What the robot's RGB-D camera sees along the walk: every frame rendered, with its `camera_to_world`
    /// pose (the input of [`crate::map::MapBuilder::add_frames`]).
    pub fn camera_frames(&self) -> Vec<(RgbdFrame, Pose)> {
        let poses: Vec<Pose> = self
            .states
            .iter()
            .map(|s| s.camera_to_world(self.config.walk.camera_height_m))
            .collect();
        let rendered = crate::sim::raster::render_all(
            &self.world,
            &poses,
            &self.config.intrinsics(),
            self.config.max_depth_m,
        );
        rendered.par_iter().map(to_rgbd).zip(poses).collect()
    }
}

/// Lays out the apartment, plans the walk and loads the meshes.
pub fn prepare(library: &AssetLibrary, config: &SimConfig) -> Result<Simulation> {
    config.validate()?;
    let vocabulary = Vocabulary::new(&library.furniture);
    let palette = TexturePalette {
        textures: library
            .textures
            .iter()
            .map(|t| {
                (
                    t.id.clone(),
                    t.name.clone(),
                    t.category.clone(),
                    [t.width_cm / 100.0, t.height_cm / 100.0],
                )
            })
            .collect(),
    };
    let layout = generate(
        config.seed,
        config.split,
        &vocabulary,
        &palette,
        &config.layout,
    );
    let grid = WalkableGrid::from_layout(&layout);
    let states = exploration_walk(&layout, &grid, config.seed, &config.walk);
    if states.is_empty() {
        return Err(Error::Config(format!(
            "seed {}: the apartment has no navigable cell",
            config.seed
        )));
    }
    let mut textures = TextureCache::default();
    let mut meshes = MeshCache::new();
    let world = build_world(&layout, &vocabulary, library, &mut textures, &mut meshes)?;
    let mut used: Vec<&str> = layout
        .rooms
        .iter()
        .flat_map(|r| [r.floor.texture_id.as_deref(), r.walls.texture_id.as_deref()])
        .flatten()
        .collect();
    used.sort();
    used.dedup();
    let texture_credits = used
        .iter()
        .filter_map(|id| library.textures.iter().find(|t| t.id == *id))
        .map(|t| {
            [
                t.id.clone(),
                t.name.clone(),
                t.creator.clone(),
                t.license.clone(),
            ]
        })
        .collect();
    Ok(Simulation {
        texture_credits,
        config: *config,
        vocabulary,
        layout,
        grid,
        states,
        world,
    })
}

impl Simulation {
    /// Renders frame `i` of the walk.
    pub fn render_frame(&self, i: usize) -> RenderedFrame {
        let pose = self.states[i].camera_to_world(self.config.walk.camera_height_m);
        render(
            &self.world,
            &pose,
            &self.config.intrinsics(),
            self.config.max_depth_m,
        )
    }
}

/// Timings of a written simulation.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SimReport {
    pub frames: usize,
    pub triangles: usize,
    pub render_seconds: f64,
    pub frames_per_second: f64,
}

/// Converts a rendered frame to a trajectory frame (`[3, H, W]` RGB).
pub fn to_rgbd(frame: &RenderedFrame) -> RgbdFrame {
    let n = frame.width * frame.height;
    let mut rgb = vec![0.0f32; 3 * n];
    for (i, c) in frame.rgb.iter().enumerate() {
        for k in 0..3 {
            rgb[k * n + i] = c[k].clamp(0.0, 1.0);
        }
    }
    RgbdFrame {
        width: frame.width,
        height: frame.height,
        rgb,
        depth_m: frame.depth_m.clone(),
    }
}

/// Renders the walk and writes `dir/trajectory.json` + frames, `dir/scene.json` and `dir/scene.png`.
/// `progress` is called with the number of frames written so far.
pub fn write_simulation(
    sim: &Simulation,
    dir: &Path,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<SimReport> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let intrinsics = sim.config.intrinsics();
    let mut writer = TrajectoryWriter::create(dir, intrinsics, DEPTH_SCALE)?;
    let mut render_seconds = 0.0;
    let chunk = 32;
    let picks = sheet_picks(sim.states.len(), 8);
    let mut sheet_frames = Vec::with_capacity(picks.len());
    for start in (0..sim.states.len()).step_by(chunk) {
        let end = (start + chunk).min(sim.states.len());
        let t0 = Instant::now();
        let frames: Vec<RenderedFrame> = (start..end)
            .into_par_iter()
            .map(|i| sim.render_frame(i))
            .collect();
        render_seconds += t0.elapsed().as_secs_f64();
        for (k, frame) in frames.iter().enumerate() {
            let pose = sim.states[start + k].camera_to_world(sim.config.walk.camera_height_m);
            writer.push_with_instance(&to_rgbd(frame), &pose, Some(&frame.instance))?;
        }
        sheet_frames.extend(
            frames
                .into_iter()
                .enumerate()
                .filter(|(k, _)| picks.contains(&(start + k)))
                .map(|(_, f)| f),
        );
        progress(end);
    }
    writer.finish()?;
    let json = scene_json(sim);
    let text =
        serde_json::to_string_pretty(&json).map_err(|e| Error::Serialization(e.to_string()))?;
    crate::core::fsutil::write_atomic(&dir.join("scene.json"), text.as_bytes())?;
    let sheet_path = dir.join("frames.png");
    frames_sheet(&sheet_frames, sim.config.max_depth_m)
        .save(&sheet_path)
        .map_err(|e| crate::core::image::image_error(&sheet_path, e))?;
    let png = dir.join("scene.png");
    scene_picture(sim)
        .save(&png)
        .map_err(|e| crate::core::image::image_error(&png, e))?;
    let frames = sim.states.len();
    Ok(SimReport {
        frames,
        triangles: sim.world.triangle_count(),
        render_seconds,
        frames_per_second: frames as f64 / render_seconds.max(1e-9),
    })
}

#[derive(Serialize)]
struct ObjectJson {
    instance_id: u16,
    class: ObjectClass,
    catalog_id: String,
    name: String,
    library: String,
    creator: String,
    license: String,
    room: String,
    /// Footprint centre (x, z) and bottom height, metres.
    position_m: [f64; 3],
    /// Width (x), height (y), depth (z) in the object's own frame, metres.
    size_m: [f64; 3],
    /// Rotation about +y; the object's front is (sin yaw, 0, cos yaw).
    yaw_rad: f64,
    /// World axis-aligned 3-D box (the object's box: yaws are quarter turns).
    box_min_m: [f64; 3],
    box_max_m: [f64; 3],
    /// Footprint polygon (x, z), counter-clockwise seen from above.
    footprint_m: [[f64; 2]; 4],
    /// Instance id of the object it stands on.
    on: Option<u16>,
}

#[derive(Serialize)]
struct Attribution {
    catalog_id: String,
    name: String,
    library: String,
    creator: String,
    license: String,
}

#[derive(Serialize)]
struct GridJson {
    cell_m: f64,
    robot_radius_m: f64,
    rows: usize,
    cols: usize,
    /// World (x, z) of the grid's corner; cell (r, c) is centred at origin + ((c + 0.5), (r + 0.5)) * cell_m.
    origin_m: [f64; 2],
    /// One string per row (z), `.` navigable, `#` blocked.
    cells: Vec<String>,
}

#[derive(Serialize)]
struct SceneJson<'a> {
    format: &'static str,
    seed: u64,
    split: Split,
    size_m: [f64; 2],
    wall_height_m: f64,
    camera: CameraJson,
    structure_instance_ids: BTreeMap<&'static str, u16>,
    rooms: &'a [super::layout::Room],
    doors: &'a [super::layout::Door],
    objects: Vec<ObjectJson>,
    navigable_grid: GridJson,
    trajectory: &'static str,
    agent_states: &'a [AgentState],
    attributions: Vec<Attribution>,
    textures: Vec<Attribution>,
}

#[derive(Serialize)]
struct CameraJson {
    intrinsics: Intrinsics,
    height_m: f64,
    max_depth_m: f32,
    step_m: f64,
    turn_deg: f64,
}

fn scene_json(sim: &Simulation) -> SceneJson<'_> {
    let layout = &sim.layout;
    let objects: Vec<ObjectJson> = layout
        .objects
        .iter()
        .map(|o| {
            let e = &sim.vocabulary.models[o.model].entry;
            let (lo, hi) = o.world_box();
            ObjectJson {
                instance_id: o.instance_id,
                class: o.class,
                catalog_id: e.id.clone(),
                name: e.name.clone(),
                library: e.library.clone(),
                creator: e.creator.clone(),
                license: e.license.clone(),
                room: layout.rooms[o.room].name.clone(),
                position_m: [o.center[0], o.elevation_m, o.center[1]],
                size_m: o.size_m,
                yaw_rad: o.yaw_rad(),
                box_min_m: lo,
                box_max_m: hi,
                footprint_m: o.footprint().corners(),
                on: o.on.map(|p| layout.objects[p].instance_id),
            }
        })
        .collect();
    let mut seen = std::collections::BTreeSet::new();
    let attributions = layout
        .objects
        .iter()
        .filter(|o| seen.insert(o.model))
        .map(|o| {
            let e = &sim.vocabulary.models[o.model].entry;
            Attribution {
                catalog_id: e.id.clone(),
                name: e.name.clone(),
                library: e.library.clone(),
                creator: e.creator.clone(),
                license: e.license.clone(),
            }
        })
        .collect();
    let textures = sim
        .texture_credits
        .iter()
        .map(|[id, name, creator, license]| Attribution {
            catalog_id: id.clone(),
            name: name.clone(),
            library: "sweethome3d default textures".into(),
            creator: creator.clone(),
            license: license.clone(),
        })
        .collect();
    SceneJson {
        format: SCENE_FORMAT,
        seed: sim.config.seed,
        split: sim.config.split,
        size_m: layout.size_m,
        wall_height_m: layout.wall_height_m,
        camera: CameraJson {
            intrinsics: sim.config.intrinsics(),
            height_m: sim.config.walk.camera_height_m,
            max_depth_m: sim.config.max_depth_m,
            step_m: sim.config.walk.step_m,
            turn_deg: sim.config.walk.turn_deg,
        },
        structure_instance_ids: BTreeMap::from([
            ("none", ID_NONE),
            ("floor", ID_FLOOR),
            ("ceiling", ID_CEILING),
            ("wall", ID_WALL),
        ]),
        rooms: &layout.rooms,
        doors: &layout.doors,
        objects,
        navigable_grid: GridJson {
            cell_m: sim.grid.cell_m,
            robot_radius_m: sim.grid.robot_radius_m,
            rows: sim.grid.rows,
            cols: sim.grid.cols,
            origin_m: [0.0, 0.0],
            cells: sim.grid.rows_text(),
        },
        trajectory: crate::core::trajectory::TRAJECTORY_FILE,
        agent_states: &sim.states,
        attributions,
        textures,
    }
}

/// A distinct colour per class (for pictures).
pub fn class_colour(class: ObjectClass) -> [u8; 3] {
    let i = ObjectClass::ALL
        .iter()
        .position(|c| *c == class)
        .unwrap_or(0) as f32;
    let hue = (i * 0.618_034) % 1.0;
    hsv(hue, 0.65, 0.85)
}

fn hsv(h: f32, s: f32, v: f32) -> [u8; 3] {
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - f * s), v * (1.0 - (1.0 - f) * s));
    let (r, g, b) = match i as i32 % 6 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

/// Colour of an instance id in instance pictures (structure in greys).
pub fn instance_colour(id: u16) -> [u8; 3] {
    match id {
        ID_NONE => [0, 0, 0],
        ID_FLOOR => [90, 90, 90],
        ID_CEILING => [200, 200, 200],
        ID_WALL => [150, 150, 150],
        n => hsv((n as f32 * 0.618_034) % 1.0, 0.75, 0.95),
    }
}

/// Which frames of an `n`-frame walk the preview sheet shows: `count` evenly spread, first and last included.
pub fn sheet_picks(n: usize, count: usize) -> Vec<usize> {
    let count = count.min(n).max(1);
    (0..count)
        .map(|k| k * n.saturating_sub(1) / count.saturating_sub(1).max(1))
        .collect()
}

/// Frames (e.g. those of [`sheet_picks`]) in three rows: RGB, depth (near = bright) and instance ids.
pub fn frames_sheet(frames: &[RenderedFrame], max_depth: f32) -> image::RgbImage {
    let count = frames.len().max(1);
    let Some(first) = frames.first() else {
        return image::RgbImage::new(1, 1);
    };
    let (w, h) = (first.width as u32, first.height as u32);
    let mut tiles = Vec::new();
    for f in frames {
        tiles.push(image::RgbImage::from_fn(w, h, |x, y| {
            let c = f.rgb[(y * w + x) as usize];
            image::Rgb(to_u8(c, 0.0))
        }));
    }
    for f in frames {
        tiles.push(image::RgbImage::from_fn(w, h, |x, y| {
            let d = f.depth_m[(y * w + x) as usize];
            if d <= 0.0 {
                image::Rgb([0, 0, 0])
            } else {
                image::Rgb(crate::core::draw::colormap(
                    1.0 - (d / max_depth).clamp(0.0, 1.0),
                ))
            }
        }));
    }
    for f in frames {
        tiles.push(image::RgbImage::from_fn(w, h, |x, y| {
            image::Rgb(instance_colour(f.instance[(y * w + x) as usize]))
        }));
    }
    crate::core::draw::contact_sheet(&tiles, count, w.max(128), 4)
}

/// Pixels per metre of `scene.png`.
const PICTURE_PX_PER_M: f64 = 56.0;
const PICTURE_MARGIN_PX: f64 = 24.0;

fn fill_rect(img: &mut image::RgbImage, r: &Rect, colour: [u8; 3]) {
    let to_px = |v: f64| (PICTURE_MARGIN_PX + v * PICTURE_PX_PER_M).round() as i64;
    let (x0, x1) = (to_px(r.min[0]), to_px(r.max[0]));
    let (y0, y1) = (to_px(r.min[1]) + 16, to_px(r.max[1]) + 16);
    for y in y0.max(0)..y1.min(img.height() as i64) {
        for x in x0.max(0)..x1.min(img.width() as i64) {
            img.put_pixel(x as u32, y as u32, image::Rgb(colour));
        }
    }
}

fn outline_rect(img: &mut image::RgbImage, r: &Rect, colour: [u8; 3]) {
    let to_px = |v: f64| (PICTURE_MARGIN_PX + v * PICTURE_PX_PER_M).round() as i64;
    let (x0, x1) = (to_px(r.min[0]), to_px(r.max[0]) - 1);
    let (y0, y1) = (to_px(r.min[1]) + 16, to_px(r.max[1]) + 15);
    let mut put = |x: i64, y: i64| {
        if x >= 0 && y >= 0 && x < img.width() as i64 && y < img.height() as i64 {
            img.put_pixel(x as u32, y as u32, image::Rgb(colour));
        }
    };
    for x in x0..=x1 {
        put(x, y0);
        put(x, y1);
    }
    for y in y0..=y1 {
        put(x0, y);
        put(x1, y);
    }
}

fn draw_line(img: &mut image::RgbImage, a: [f64; 2], b: [f64; 2], colour: [u8; 3]) {
    let to_px = |p: [f64; 2]| {
        [
            PICTURE_MARGIN_PX + p[0] * PICTURE_PX_PER_M,
            PICTURE_MARGIN_PX + p[1] * PICTURE_PX_PER_M + 16.0,
        ]
    };
    let (pa, pb) = (to_px(a), to_px(b));
    let steps = ((pb[0] - pa[0]).abs().max((pb[1] - pa[1]).abs()).ceil() as usize).max(1);
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let x = (pa[0] + t * (pb[0] - pa[0])).round() as i64;
        let y = (pa[1] + t * (pb[1] - pa[1])).round() as i64;
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let (px, py) = (x + dx, y + dy);
            if px >= 0 && py >= 0 && px < img.width() as i64 && py < img.height() as i64 {
                img.put_pixel(px as u32, py as u32, image::Rgb(colour));
            }
        }
    }
}

fn to_u8(c: [f32; 3], lighten: f32) -> [u8; 3] {
    std::array::from_fn(|k| {
        ((c[k] * (1.0 - lighten) + lighten).clamp(0.0, 1.0) * 255.0).round() as u8
    })
}

/// The top-down picture: rooms (floor colour), walls, furniture footprints coloured and labelled by class,
/// the walk (red, start in green) and a title.
pub fn scene_picture(sim: &Simulation) -> image::RgbImage {
    let layout = &sim.layout;
    let w = (layout.size_m[0] * PICTURE_PX_PER_M + 2.0 * PICTURE_MARGIN_PX).ceil() as u32;
    let h = (layout.size_m[1] * PICTURE_PX_PER_M + 2.0 * PICTURE_MARGIN_PX).ceil() as u32 + 16;
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    // Floors: the floor material's mean colour, lightened.
    for (i, room) in layout.rooms.iter().enumerate() {
        let floor = sim
            .world
            .instances
            .iter()
            .filter(|inst| inst.id == ID_FLOOR)
            .nth(i)
            .map(|inst| inst.mesh.materials[0].mean_colour())
            .unwrap_or(room.floor.colour);
        fill_rect(&mut img, &room.rect, to_u8(floor, 0.45));
    }
    for wall in &layout.walls {
        if wall.min[1] > 0.0 {
            continue; // lintel over a door
        }
        fill_rect(
            &mut img,
            &Rect::new(wall.min[0], wall.min[2], wall.max[0], wall.max[2]),
            [40, 40, 40],
        );
    }
    let mut objects: Vec<&super::layout::PlacedObject> = layout.objects.iter().collect();
    objects.sort_by_key(|o| o.on.is_some());
    for o in &objects {
        let f = o.footprint();
        fill_rect(&mut img, &f, class_colour(o.class));
        outline_rect(&mut img, &f, [30, 30, 30]);
    }
    for pair in sim.states.windows(2) {
        draw_line(
            &mut img,
            [pair[0].x, pair[0].z],
            [pair[1].x, pair[1].z],
            [220, 30, 30],
        );
    }
    if let Some(s) = sim.states.first() {
        let r = Rect::from_center(s.x, s.z, 0.2, 0.2);
        fill_rect(&mut img, &r, [20, 170, 40]);
    }
    for o in &objects {
        let label = o.class.phrase();
        let c = o.footprint().center();
        let tw = crate::core::draw::text_width(&label, 1) as f64;
        let x = (PICTURE_MARGIN_PX + c[0] * PICTURE_PX_PER_M - tw / 2.0).round() as i64;
        let y = (PICTURE_MARGIN_PX + c[1] * PICTURE_PX_PER_M + 16.0 - 3.0).round() as i64
            + if o.on.is_some() { 9 } else { 0 };
        for (dx, dy) in [(-1, 0), (1, 0), (0, -1), (0, 1)] {
            crate::core::draw::draw_text(&mut img, x + dx, y + dy, &label, 1, [255, 255, 255]);
        }
        crate::core::draw::draw_text(&mut img, x, y, &label, 1, [0, 0, 0]);
    }
    for room in &layout.rooms {
        let label = room.name.to_uppercase();
        let x = (PICTURE_MARGIN_PX + room.rect.min[0] * PICTURE_PX_PER_M + 8.0) as i64;
        let y = (PICTURE_MARGIN_PX + room.rect.min[1] * PICTURE_PX_PER_M + 16.0 + 8.0) as i64;
        crate::core::draw::draw_text(&mut img, x, y, &label, 1, [70, 70, 160]);
    }
    let title = format!(
        "seed {}  split {}  {:.1} x {:.1} m  {} objects  {} frames",
        sim.config.seed,
        sim.config.split.name(),
        layout.size_m[0],
        layout.size_m[1],
        layout.objects.len(),
        sim.states.len()
    );
    crate::core::draw::draw_text(&mut img, PICTURE_MARGIN_PX as i64, 8, &title, 2, [0, 0, 0]);
    img
}
