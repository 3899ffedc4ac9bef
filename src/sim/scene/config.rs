//! What a simulation is set up with, and the prepared simulation.

use rayon::prelude::*;
use serde::Serialize;

use crate::core::error::{Error, Result};
use crate::core::geometry::{Intrinsics, Pose};
use crate::core::trajectory::RgbdFrame;

#[allow(unused_imports)]
use super::*;
use crate::sim::catalog::AssetLibrary;
use crate::sim::classes::{Split, Vocabulary};
use crate::sim::layout::{generate, Layout, LayoutOptions, TexturePalette, MAX_FURNITURE_STRETCH};
use crate::sim::mesh::TextureCache;
use crate::sim::raster::{render, RenderedFrame, World};
use crate::sim::walk::{exploration_walk, AgentState, WalkConfig};
use crate::sim::walkable::WalkableGrid;
use crate::sim::world::{build_world, MeshCache};

/// The format tag of `scene.json`.
pub(crate) const SCENE_FORMAT: &str = "lernr-scene/1";
/// Depth range of the simulated sensor, metres (Habitat's default).
pub(crate) const DEFAULT_MAX_DEPTH_M: f32 = 10.0;
/// Depth PNG units per metre.
pub(crate) const DEPTH_SCALE: f64 = 1000.0;

/// What to simulate.
#[derive(Debug, Clone, Copy)]
pub struct SimConfig {
    /// Layout seed (and walk seed unless `walk_seed` is given).
    pub seed: u64,
    /// Seed of the exploration walk alone, so that walks can differ through the same apartment (`None`: the
    /// layout seed, as before).
    pub walk_seed: Option<u64>,
    pub split: Split,
    pub walk: WalkConfig,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Horizontal field of view, degrees (square pixels, principal point at the image centre).
    pub hfov_deg: f64,
    pub max_depth_m: f32,
    /// Layout variations (default: catalogue-sized furniture).
    pub layout: LayoutOptions,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            walk_seed: None,
            split: Split::Train,
            walk: WalkConfig::default(),
            width_px: 128,
            height_px: 128,
            hfov_deg: 90.0,
            max_depth_m: DEFAULT_MAX_DEPTH_M,
            layout: LayoutOptions::default(),
        }
    }
}

impl SimConfig {
    /// The camera: square pixels, principal point at (W/2, H/2), `fx = W/2 / tan(hfov/2)` (exactly W/2 at 90°,
    /// Habitat's camera).
    pub fn intrinsics(&self) -> Intrinsics {
        let f = if self.hfov_deg == 90.0 {
            self.width_px as f64 / 2.0
        } else {
            self.width_px as f64 / 2.0 / (self.hfov_deg.to_radians() / 2.0).tan()
        };
        Intrinsics {
            width: self.width_px,
            height: self.height_px,
            fx: f,
            fy: f,
            cx: self.width_px as f64 / 2.0,
            cy: self.height_px as f64 / 2.0,
        }
    }

    pub(crate) fn validate(&self) -> Result<()> {
        if !(8..=2048).contains(&self.width_px) || !(8..=2048).contains(&self.height_px) {
            return Err(Error::Config(format!(
                "image sides must be 8..=2048 px, got {}x{}",
                self.width_px, self.height_px
            )));
        }
        if !(self.hfov_deg >= 10.0 && self.hfov_deg <= 150.0) {
            return Err(Error::Config(format!(
                "the horizontal field of view must be 10..=150 degrees, got {}",
                self.hfov_deg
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
    let vocabulary = Vocabulary::of_library(library);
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
    let states = exploration_walk(
        &layout,
        &grid,
        config.walk_seed.unwrap_or(config.seed),
        &config.walk,
    );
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
