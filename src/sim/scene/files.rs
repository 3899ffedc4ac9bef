//! Writing a simulation: the trajectory, scene.json and the pictures' inputs.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::core::error::{Error, Result};
use crate::core::geometry::Intrinsics;
use crate::core::trajectory::TrajectoryWriter;

#[allow(unused_imports)]
use super::*;
use crate::sim::classes::{ObjectClass, Split};
use crate::sim::raster::{RenderedFrame, ID_CEILING, ID_FLOOR, ID_NONE, ID_WALL};
use crate::sim::walk::AgentState;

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
pub(super) struct ObjectJson {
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
pub(super) struct Attribution {
    catalog_id: String,
    name: String,
    library: String,
    creator: String,
    license: String,
}

#[derive(Serialize)]
pub(super) struct GridJson {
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
pub(super) struct SceneJson<'a> {
    format: &'static str,
    seed: u64,
    /// Present when the walk had its own seed.
    #[serde(skip_serializing_if = "Option::is_none")]
    walk_seed: Option<u64>,
    split: Split,
    size_m: [f64; 2],
    wall_height_m: f64,
    camera: CameraJson,
    structure_instance_ids: BTreeMap<&'static str, u16>,
    rooms: &'a [crate::sim::layout::Room],
    doors: &'a [crate::sim::layout::Door],
    objects: Vec<ObjectJson>,
    navigable_grid: GridJson,
    trajectory: &'static str,
    agent_states: &'a [AgentState],
    attributions: Vec<Attribution>,
    textures: Vec<Attribution>,
}

#[derive(Serialize)]
pub(super) struct CameraJson {
    intrinsics: Intrinsics,
    height_m: f64,
    max_depth_m: f32,
    step_m: f64,
    turn_deg: f64,
}

pub(super) fn scene_json(sim: &Simulation) -> SceneJson<'_> {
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
        walk_seed: sim.config.walk_seed,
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
