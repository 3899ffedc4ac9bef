//! Training and evaluation data from simulated walks: frames with patch labels, object crops and views, recolouring.

#[allow(unused_imports)]
use super::*;
use crate::core::error::Result;
use crate::core::image::resize_bilinear;
use crate::core::rng::SimRng;
use crate::models::household::HouseholdVlConfig;
use crate::sim::catalog::AssetLibrary;
use crate::sim::classes::{ObjectClass, Split};
use crate::sim::dataset::{frame_labels, MIN_PATCH_PURITY};
use crate::sim::layout::LayoutOptions;
use crate::sim::raster::render;
use crate::sim::scene::{prepare, SimConfig, Simulation};
use crate::sim::walk::AgentState;
use rayon::prelude::*;

/// Logit scale of the cosine losses (the one the model is queried with).
pub(crate) const LOGIT_SCALE: f64 = crate::models::household::HOUSEHOLD_LOGIT_SCALE as f64;

/// One training or evaluation image: `[3, S, S]` RGB in [0, 1] and its targets.
#[derive(Debug, Clone)]
pub struct Sample {
    pub rgb: Vec<f32>,
    /// Row-major grid labels: frames from the instance ids; crops the object's class on the patches its mask
    /// covers at least half of (other patches unlabelled; used with [`TrainConfig::crop_patches`]).
    pub patch_labels: Vec<Option<u16>>,
    /// Object class index (crops).
    pub class: Option<u16>,
    /// Crops: which of the `S × S` pixels show the object itself (row-major), for background replacement;
    /// empty for frames (and where unknown: no replacement).
    pub object_mask: Vec<bool>,
}

/// Where the samples come from.
#[derive(Debug, Clone, Copy)]
pub struct DataConfig {
    pub split: Split,
    pub first_seed: u64,
    pub scenes: usize,
    pub frames_per_scene: usize,
    /// Keep every n-th frame of each walk.
    pub frame_stride: usize,
    /// Extra object-centred views per object (camera on a free cell 0.8–3 m away, looking at it): balance the
    /// classes and show each model from many sides. 0 for evaluation data (walk frames only).
    pub views_per_object: usize,
    /// Probability that a piece of furniture of a scene is shown in other colours in every frame of it
    /// (`furniture_recolouring`), aimed at held-out models that differ from the training ones in colour and
    /// texture (0.5 measured no better than 0, see the model card). 0 for evaluation data.
    pub recolour_prob: f64,
    /// Largest per-axis scale factor of the furniture against its catalogue size
    /// ([`LayoutOptions::furniture_stretch`]): models of other proportions than the training catalogue's,
    /// aimed at held-out models of other shapes. 1 (catalogue sizes) for evaluation data.
    pub furniture_stretch: f64,
    /// Share of each class's models the apartments draw from ([`LayoutOptions::model_share`]; 1: all, the
    /// shipped recipe and what evaluation data uses): the ablation of how many distinct models per class
    /// training needs.
    pub model_share: f64,
}

/// The square window `(x0, y0, side)` around `bbox` (a margin of 20 % of its longer side plus 4 px, clamped to
/// a `size × size` frame) that object crops are cut from.
pub(crate) fn crop_window(size: usize, bbox: [usize; 4]) -> (usize, usize, usize) {
    let [x0, y0, x1, y1] = bbox;
    let (cx, cy) = ((x0 + x1) as f64 / 2.0, (y0 + y1) as f64 / 2.0);
    let half = (((x1 - x0).max(y1 - y0) as f64) * 0.6 + 4.0).min(size as f64 / 2.0);
    let bx0 = (cx - half).clamp(0.0, size as f64 - 2.0 * half).round() as usize;
    let by0 = (cy - half).clamp(0.0, size as f64 - 2.0 * half).round() as usize;
    let side = ((2.0 * half).round() as usize).clamp(2, size - bx0.max(by0));
    (bx0, by0, side)
}

/// The `crop_window` around `bbox` of a `[3, size, size]` image, resized to `out × out`.
pub fn crop_resized(rgb: &[f32], size: usize, bbox: [usize; 4], out: usize) -> Vec<f32> {
    let (bx0, by0, side) = crop_window(size, bbox);
    let mut crop = vec![0f32; 3 * side * side];
    for c in 0..3 {
        for y in 0..side {
            let row = (c * size + by0 + y) * size + bx0;
            crop[(c * side + y) * side..(c * side + y + 1) * side]
                .copy_from_slice(&rgb[row..row + side]);
        }
    }
    resize_bilinear(&crop, 3, side, side, out, out)
}

/// Which pixels of the `out × out` [`crop_resized`] image show instance `id` of a `size × size` instance image
/// (nearest-neighbour resampling).
pub(crate) fn crop_mask(
    instance: &[u16],
    size: usize,
    bbox: [usize; 4],
    id: u16,
    out: usize,
) -> Vec<bool> {
    let (bx0, by0, side) = crop_window(size, bbox);
    let mut mask = Vec::with_capacity(out * out);
    for y in 0..out {
        let sy = by0 + ((y as f64 + 0.5) * side as f64 / out as f64) as usize;
        for x in 0..out {
            let sx = bx0 + ((x as f64 + 0.5) * side as f64 / out as f64) as usize;
            mask.push(instance[sy.min(size - 1) * size + sx.min(size - 1)] == id);
        }
    }
    mask
}

/// Renders the scenes and collects frame samples (with patch labels) and object-crop samples.
pub fn collect_samples(
    library: &AssetLibrary,
    data: &DataConfig,
    model: &HouseholdVlConfig,
) -> Result<(Vec<Sample>, Vec<Sample>)> {
    let size = model.image_size;
    let grid = model.grid();
    let (mut frames, mut crops) = (Vec::new(), Vec::new());
    for s in 0..data.scenes {
        let mut cfg = SimConfig {
            seed: data.first_seed + s as u64,
            split: data.split,
            width_px: size as u32,
            height_px: size as u32,
            layout: LayoutOptions {
                furniture_stretch: data.furniture_stretch,
                model_share: data.model_share,
            },
            ..SimConfig::default()
        };
        cfg.walk.frames = data.frames_per_scene;
        let sim = prepare(library, &cfg)?;
        let mut poses: Vec<(AgentState, Option<u16>)> = (0..sim.states.len())
            .step_by(data.frame_stride.max(1))
            .map(|i| (sim.states[i], None))
            .collect();
        poses.extend(object_views(&sim, data.views_per_object, cfg.seed));
        let recolouring = furniture_recolouring(&sim, data.recolour_prob, cfg.seed);
        type Rendered = (Vec<f32>, Vec<u16>, crate::sim::dataset::FrameLabels);
        let rendered: Vec<Rendered> = poses
            .par_iter()
            .map(|(state, _)| {
                let pose = state.camera_to_world(sim.config.walk.camera_height_m);
                let mut frame = render(
                    &sim.world,
                    &pose,
                    &sim.config.intrinsics(),
                    sim.config.max_depth_m,
                );
                recolour(&mut frame, &recolouring);
                let labels = frame_labels(&sim.layout, &frame, grid, [state.x, state.z]);
                let rgb = crate::sim::scene::to_rgbd(&frame).rgb;
                (rgb, frame.instance, labels)
            })
            .collect();
        for ((rgb, instance, labels), (_, target)) in rendered.into_iter().zip(&poses) {
            for crop in &labels.crops {
                // An object-centred view gives the crop of its object only (others come from the walk).
                if target.is_some_and(|id| id != crop.instance_id) {
                    continue;
                }
                let class = class_index(crop.class);
                let object_mask = crop_mask(&instance, size, crop.bbox, crop.instance_id, size);
                crops.push(Sample {
                    rgb: crop_resized(&rgb, size, crop.bbox, size),
                    patch_labels: mask_patch_labels(&object_mask, size, grid, class),
                    class: Some(class),
                    object_mask,
                });
            }
            frames.push(Sample {
                rgb,
                patch_labels: labels.patch_labels,
                class: None,
                object_mask: Vec::new(),
            });
        }
    }
    Ok((frames, crops))
}

/// `label` on the patches of a `grid × grid` split of a `size × size` mask that the mask covers at least
/// [`MIN_PATCH_PURITY`] of (the frames' patch-label threshold: half), None elsewhere (row-major).
pub(crate) fn mask_patch_labels(
    mask: &[bool],
    size: usize,
    grid: usize,
    label: u16,
) -> Vec<Option<u16>> {
    let side = size / grid.max(1);
    (0..grid * grid)
        .map(|p| {
            let (py, px) = (p / grid, p % grid);
            let covered = (0..side)
                .flat_map(|y| (0..side).map(move |x| (py * side + y) * size + px * side + x))
                .filter(|&i| mask.get(i).copied().unwrap_or(false))
                .count();
            (covered as f32 >= MIN_PATCH_PURITY * (side * side) as f32).then_some(label)
        })
        .collect()
}

pub(super) fn class_index(class: ObjectClass) -> u16 {
    ObjectClass::ALL
        .iter()
        .position(|c| *c == class)
        .expect("every class is in ObjectClass::ALL") as u16
}

/// Up to `per_object` camera states per object of the scene: on free cells of the object's room 0.8–3 m from
/// its centre, looking at it (±0.2 rad). Deterministic in `seed`.
pub(crate) fn object_views(
    sim: &Simulation,
    per_object: usize,
    seed: u64,
) -> Vec<(AgentState, Option<u16>)> {
    let mut rng = SimRng::new(seed, 11);
    let mut out = Vec::new();
    for object in &sim.layout.objects {
        let room = &sim.layout.rooms[object.room].rect;
        let [ox, oz] = object.center;
        let mut found = 0;
        for _ in 0..per_object * 20 {
            if found == per_object {
                break;
            }
            let dist = rng.range(0.8, 3.0);
            let angle = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
            let (x, z) = (ox + dist * angle.cos(), oz + dist * angle.sin());
            if !room.contains(x, z) {
                continue;
            }
            let Some((r, c)) = sim.grid.cell_of(x, z) else {
                continue;
            };
            if !sim.grid.is_free(r, c) {
                continue;
            }
            // The camera looks along (-sin yaw, -cos yaw).
            let yaw = (-(ox - x)).atan2(-(oz - z)) + rng.range(-0.2, 0.2);
            out.push((AgentState { x, z, yaw_rad: yaw }, Some(object.instance_id)));
            found += 1;
        }
    }
    out
}

/// A colour transform of linear RGB (row-major 3 × 3, applied as `M · rgb`).
pub(crate) type ColourMatrix = [[f32; 3]; 3];

/// `brightness · (P + saturation · (R(hue) − P))`: rotates hues by `hue_rad` about the grey axis (`R`, Rodrigues'
/// formula about `(1, 1, 1)/√3`), scales the colour's distance from grey by `saturation`, then its brightness;
/// `P` projects onto the grey axis, so greys stay grey (scaled by `brightness`).
pub(crate) fn colour_matrix(hue_rad: f64, saturation: f64, brightness: f64) -> ColourMatrix {
    let (s, c) = hue_rad.sin_cos();
    let k = 1.0 / 3f64.sqrt();
    // The cross-product matrix of the unit grey axis.
    let cross = [[0.0, -k, k], [k, 0.0, -k], [-k, k, 0.0]];
    std::array::from_fn(|r| {
        std::array::from_fn(|q| {
            let identity = if r == q { 1.0 } else { 0.0 };
            let grey = 1.0 / 3.0;
            let rotation = c * identity + s * cross[r][q] + (1.0 - c) * grey;
            (brightness * (grey + saturation * (rotation - grey))) as f32
        })
    })
}

/// Draws, for every piece of furniture of `sim` (indexed by instance id), with probability `prob` a random
/// [`colour_matrix`]: any hue rotation, saturation 0.3–1.3, brightness 0.75–1.2. Seeded by the scene's `seed`.
pub(crate) fn furniture_recolouring(
    sim: &Simulation,
    prob: f64,
    seed: u64,
) -> Vec<Option<ColourMatrix>> {
    let mut rng = SimRng::new(seed, RECOLOUR_STREAM);
    let ids = sim.layout.objects.iter().map(|o| o.instance_id as usize);
    let mut table = vec![None; ids.clone().max().map_or(0, |m| m + 1)];
    for id in ids {
        // Every object draws the same numbers whether or not it is recoloured: one object's chance does not
        // shift the others' colours.
        let recoloured = rng.chance(prob);
        let m = colour_matrix(
            rng.range(-std::f64::consts::PI, std::f64::consts::PI),
            rng.range(0.3, 1.3),
            rng.range(0.75, 1.2),
        );
        table[id] = recoloured.then_some(m);
    }
    table
}

pub(super) const RECOLOUR_STREAM: u64 = 29;

/// Applies each pixel's instance's colour matrix from `table` (shading is a scalar factor of the material
/// colour, so this equals rendering recoloured materials); other pixels stay as they are.
pub fn recolour(frame: &mut crate::sim::raster::RenderedFrame, table: &[Option<ColourMatrix>]) {
    for (rgb, id) in frame.rgb.iter_mut().zip(&frame.instance) {
        if let Some(Some(m)) = table.get(*id as usize) {
            *rgb = apply_colour(m, *rgb);
        }
    }
}

/// `m · rgb`.
pub(super) fn apply_colour(m: &ColourMatrix, rgb: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|r| m[r][0] * rgb[0] + m[r][1] * rgb[1] + m[r][2] * rgb[2])
}
