//! The picture of a localization: the best score per cell over the map's observed area, the candidates as
//! numbered stars with their headings as arrows, the query's cells where the best pose puts them, and the
//! true pose when it is known.

use crate::core::draw::draw_arrow;
use crate::map::picture::score_heatmap_framed;
use crate::map::LatentMap;

use super::correlate::rotate_offset;
use super::{Location, QueryPatch};

/// Colours: best candidate, other candidates, the query's footprint, the true pose.
const BEST: [u8; 3] = [255, 60, 60];
const OTHER: [u8; 3] = [255, 255, 255];
const FOOTPRINT: [u8; 3] = [0, 200, 255];
const TRUTH: [u8; 3] = [40, 220, 60];

/// Draws `location` on `map` (image x ↔ map x, image y ↔ map z, as [`crate::map::picture::score_heatmap`]);
/// `query` adds its cells at the best pose (cyan dots), `truth` the true camera `(x, z, yaw)` in the map frame
/// (metres, radians) as a green arrow.
pub fn location_picture(
    map: &LatentMap,
    location: &Location,
    query: Option<&QueryPatch>,
    truth: Option<(f64, f64, f64)>,
    title: &str,
) -> image::RgbImage {
    let scores: Vec<f32> = location
        .cell_scores
        .iter()
        .map(|v| if v.is_finite() { v.max(0.0) } else { 0.0 })
        .collect();
    let stars: Vec<(usize, usize)> = location.candidates.iter().map(|c| c.cell).collect();
    let (mut img, frame) = score_heatmap_framed(map, &scores, &map.rnr_count, &stars, title);
    let px = frame.px_per_cell() as f32;
    let length = (px * 4.0).max(20.0);
    let thickness = if px >= 6.0 { 2 } else { 1 };
    let s = map.grid.size_cells;
    if let (Some(query), Some(best)) = (query, location.best()) {
        for &offset in &query.offsets_cells {
            let [dr, dc] = rotate_offset(offset, best.yaw_rad);
            let (r, c) = (
                best.cell.0 as i64 + dr as i64,
                best.cell.1 as i64 + dc as i64,
            );
            if r < 0 || c < 0 || r >= s as i64 || c >= s as i64 {
                continue;
            }
            let (x, y) = frame.to_px(r as f64 + 0.5, c as f64 + 0.5);
            let (x, y) = (x.round() as i64, y.round() as i64);
            if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                img.put_pixel(x as u32, y as u32, image::Rgb(FOOTPRINT));
            }
        }
    }
    for (i, c) in location.candidates.iter().enumerate().rev() {
        let from = frame.to_px(c.cell.0 as f64 + 0.5, c.cell.1 as f64 + 0.5);
        let dir = (-(c.yaw_rad.sin()) as f32, -(c.yaw_rad.cos()) as f32);
        let color = if i == 0 { BEST } else { OTHER };
        draw_arrow(&mut img, from, dir, length, thickness, color);
    }
    if let Some((x, z, yaw)) = truth {
        let cs = map.grid.cell_size_m;
        let half = (s / 2) as f64;
        let from = frame.to_px(x / cs + half, z / cs + half);
        let dir = (-(yaw.sin()) as f32, -(yaw.cos()) as f32);
        draw_arrow(&mut img, from, dir, length, thickness + 1, TRUTH);
    }
    img
}
