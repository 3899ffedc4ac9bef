//! Pictures of a simulation: class colours, frame sheets and the top-down scene picture.

#[allow(unused_imports)]
use super::*;
use crate::sim::classes::ObjectClass;
use crate::sim::layout::Rect;
use crate::sim::raster::{RenderedFrame, ID_CEILING, ID_FLOOR, ID_NONE, ID_WALL};

/// A distinct colour per class (for pictures).
pub(crate) fn class_colour(class: ObjectClass) -> [u8; 3] {
    let i = ObjectClass::ALL
        .iter()
        .position(|c| *c == class)
        .unwrap_or(0) as f32;
    let hue = (i * 0.618_034) % 1.0;
    hsv(hue, 0.65, 0.85)
}

pub(super) fn hsv(h: f32, s: f32, v: f32) -> [u8; 3] {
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
pub(crate) fn instance_colour(id: u16) -> [u8; 3] {
    match id {
        ID_NONE => [0, 0, 0],
        ID_FLOOR => [90, 90, 90],
        ID_CEILING => [200, 200, 200],
        ID_WALL => [150, 150, 150],
        n => hsv((n as f32 * 0.618_034) % 1.0, 0.75, 0.95),
    }
}

/// Which frames of an `n`-frame walk the preview sheet shows: `count` evenly spread, first and last included.
pub(crate) fn sheet_picks(n: usize, count: usize) -> Vec<usize> {
    let count = count.min(n).max(1);
    (0..count)
        .map(|k| k * n.saturating_sub(1) / count.saturating_sub(1).max(1))
        .collect()
}

/// Frames (e.g. those of [`sheet_picks`]) in three rows: RGB, depth (near = bright) and instance ids.
pub(crate) fn frames_sheet(frames: &[RenderedFrame], max_depth: f32) -> image::RgbImage {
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
pub(super) const PICTURE_PX_PER_M: f64 = 56.0;
pub(super) const PICTURE_MARGIN_PX: f64 = 24.0;

pub(super) fn fill_rect(img: &mut image::RgbImage, r: &Rect, colour: [u8; 3]) {
    let to_px = |v: f64| (PICTURE_MARGIN_PX + v * PICTURE_PX_PER_M).round() as i64;
    let (x0, x1) = (to_px(r.min[0]), to_px(r.max[0]));
    let (y0, y1) = (to_px(r.min[1]) + 16, to_px(r.max[1]) + 16);
    for y in y0.max(0)..y1.min(img.height() as i64) {
        for x in x0.max(0)..x1.min(img.width() as i64) {
            img.put_pixel(x as u32, y as u32, image::Rgb(colour));
        }
    }
}

pub(super) fn outline_rect(img: &mut image::RgbImage, r: &Rect, colour: [u8; 3]) {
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

pub(super) fn draw_line(img: &mut image::RgbImage, a: [f64; 2], b: [f64; 2], colour: [u8; 3]) {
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

pub(super) fn to_u8(c: [f32; 3], lighten: f32) -> [u8; 3] {
    std::array::from_fn(|k| {
        ((c[k] * (1.0 - lighten) + lighten).clamp(0.0, 1.0) * 255.0).round() as u8
    })
}

/// The top-down picture: rooms (floor colour), walls, furniture footprints coloured and labelled by class,
/// the walk (red, start in green) and a title.
pub(crate) fn scene_picture(sim: &Simulation) -> image::RgbImage {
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
    let mut objects: Vec<&crate::sim::layout::PlacedObject> = layout.objects.iter().collect();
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
