//! Supervision for vision-language training from simulated walks: per-patch labels from the instance-id image,
//! captions from what a frame shows and the room it is taken in, and object crops for zero-shot evaluation.
//!
//! Labels are indices into [`label_vocabulary`]: the object classes, then the building's surfaces. A patch is
//! labelled by the label covering most of its pixels when that label covers at least [`MIN_PATCH_PURITY`] of
//! them (pixels with no depth reading do not vote); otherwise it is left unlabelled.

use serde::Serialize;

use super::classes::ObjectClass;
use super::layout::{Layout, RoomKind};
use super::raster::{RenderedFrame, ID_CEILING, ID_FLOOR, ID_NONE, ID_WALL};
use super::scene::Simulation;
pub use crate::core::labels::{label_prompt, label_prompts, label_vocabulary, SURFACES};

/// Share of a patch's pixels its majority label must cover.
pub const MIN_PATCH_PURITY: f32 = 0.5;
/// Share of a frame an object must cover to be named in the caption.
pub(crate) const MIN_CAPTION_SHARE: f32 = 0.02;
/// Pixels an object must cover to give an evaluation crop.
pub(crate) const MIN_CROP_PIXELS: usize = 400;

/// The label index of an instance id of `layout` (None for no hit).
pub fn label_of(layout: &Layout, id: u16) -> Option<u16> {
    let n = ObjectClass::ALL.len() as u16;
    match id {
        ID_NONE => None,
        ID_FLOOR => Some(n),
        ID_WALL => Some(n + 1),
        ID_CEILING => Some(n + 2),
        k => {
            let object = layout.objects.get(k as usize - 1)?;
            ObjectClass::ALL
                .iter()
                .position(|c| *c == object.class)
                .map(|p| p as u16)
        }
    }
}

/// An object seen in a frame: its pixel bounding box (inclusive) and class.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectCrop {
    pub instance_id: u16,
    pub class: ObjectClass,
    /// `[x0, y0, x1, y1]` pixels, inclusive.
    pub bbox: [usize; 4],
    pub pixels: usize,
}

/// Supervision of one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameLabels {
    /// Patches per side.
    pub grid: usize,
    /// Row-major `grid × grid` label indices (None: no clear majority).
    pub patch_labels: Vec<Option<u16>>,
    /// Object classes covering at least `MIN_CAPTION_SHARE` of the frame, most pixels first.
    pub visible_classes: Vec<ObjectClass>,
    /// The room the camera stands in.
    pub room: Option<RoomKind>,
    /// "a bedroom with a bed, a lamp and a wardrobe".
    pub caption: String,
    pub crops: Vec<ObjectCrop>,
}

/// Labels of a rendered frame on a `grid × grid` patch grid (the frame side must be a multiple of `grid`).
pub fn frame_labels(
    layout: &Layout,
    frame: &RenderedFrame,
    grid: usize,
    camera_xz: [f64; 2],
) -> FrameLabels {
    let (w, h) = (frame.width, frame.height);
    let (pw, ph) = (w / grid.max(1), h / grid.max(1));
    let vocab_len = label_vocabulary().len();
    let mut patch_labels = Vec::with_capacity(grid * grid);
    for gy in 0..grid {
        for gx in 0..grid {
            let mut votes = vec![0usize; vocab_len];
            for y in gy * ph..(gy + 1) * ph {
                for x in gx * pw..(gx + 1) * pw {
                    if let Some(l) = label_of(layout, frame.instance[y * w + x]) {
                        votes[l as usize] += 1;
                    }
                }
            }
            let (best, count) = votes
                .iter()
                .enumerate()
                .max_by_key(|(i, c)| (**c, usize::MAX - *i))
                .map(|(i, c)| (i, *c))
                .unwrap_or((0, 0));
            let purity = count as f32 / (pw * ph).max(1) as f32;
            patch_labels.push((purity >= MIN_PATCH_PURITY).then_some(best as u16));
        }
    }
    // Objects: pixel counts and boxes.
    let mut boxes: std::collections::BTreeMap<u16, ([usize; 4], usize)> =
        std::collections::BTreeMap::new();
    for y in 0..h {
        for x in 0..w {
            let id = frame.instance[y * w + x];
            if id == ID_NONE || id >= ID_FLOOR {
                continue;
            }
            let e = boxes.entry(id).or_insert(([x, y, x, y], 0));
            e.0 = [e.0[0].min(x), e.0[1].min(y), e.0[2].max(x), e.0[3].max(y)];
            e.1 += 1;
        }
    }
    let mut class_pixels: std::collections::BTreeMap<ObjectClass, usize> =
        std::collections::BTreeMap::new();
    let mut crops = Vec::new();
    for (&id, &(bbox, pixels)) in &boxes {
        let Some(object) = layout.objects.get(id as usize - 1) else {
            continue;
        };
        *class_pixels.entry(object.class).or_default() += pixels;
        if pixels >= MIN_CROP_PIXELS {
            crops.push(ObjectCrop {
                instance_id: id,
                class: object.class,
                bbox,
                pixels,
            });
        }
    }
    let mut visible: Vec<(ObjectClass, usize)> = class_pixels
        .into_iter()
        .filter(|(_, p)| *p as f32 >= MIN_CAPTION_SHARE * (w * h) as f32)
        .collect();
    visible.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let visible_classes: Vec<ObjectClass> = visible.into_iter().map(|(c, _)| c).collect();
    let room = layout
        .rooms
        .iter()
        .find(|r| r.rect.contains(camera_xz[0], camera_xz[1]))
        .map(|r| r.kind);
    let caption = caption(room, &visible_classes);
    FrameLabels {
        grid,
        patch_labels,
        visible_classes,
        room,
        caption,
        crops,
    }
}

/// "a kitchen with a refrigerator and an oven"; "a hallway" when nothing is visible.
pub fn caption(room: Option<RoomKind>, classes: &[ObjectClass]) -> String {
    let article = |s: &str| {
        if s.starts_with(['a', 'e', 'i', 'o', 'u']) {
            format!("an {s}")
        } else {
            format!("a {s}")
        }
    };
    let place = room
        .map(|r| article(r.name()))
        .unwrap_or_else(|| "a room".into());
    let things: Vec<String> = classes.iter().map(|c| article(&c.phrase())).collect();
    match things.len() {
        0 => place,
        1 => format!("{place} with {}", things[0]),
        n => format!(
            "{place} with {} and {}",
            things[..n - 1].join(", "),
            things[n - 1]
        ),
    }
}

/// Labels of frame `i` of a simulation (renders it).
pub fn simulation_frame_labels(
    sim: &Simulation,
    i: usize,
    grid: usize,
) -> (RenderedFrame, FrameLabels) {
    let frame = sim.render_frame(i);
    let s = sim.states[i];
    let labels = frame_labels(&sim.layout, &frame, grid, [s.x, s.z]);
    (frame, labels)
}
