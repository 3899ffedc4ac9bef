//! The top-down picture of the occupancy with paths and objects.

use super::*;

/// Top-down picture of the occupancy (free light, near obstacles darker, obstacles dark, unknown grey) with
/// paths (blue), their starts (green) and ends (red), the objects they go to (purple, the aim point's cell
/// brighter) and an optional robot position (orange), `px` pixels per cell, cropped to the known cells.
pub(crate) fn occupancy_picture(
    occupancy: &Occupancy,
    legs: &[(&PlannedPath, Option<&ObjectEstimate>)],
    robot: Option<(usize, usize)>,
    px: u32,
) -> image::RgbImage {
    let s = occupancy.size_cells;
    let known: Vec<usize> = (0..s * s)
        .filter(|&c| occupancy.state[c] != CellState::Unknown)
        .collect();
    let (mut r0, mut r1, mut q0, mut q1) = (0, s - 1, 0, s - 1);
    if !known.is_empty() {
        r0 = known
            .iter()
            .map(|c| c / s)
            .min()
            .unwrap_or(0)
            .saturating_sub(2);
        r1 = (known.iter().map(|c| c / s).max().unwrap_or(s - 1) + 2).min(s - 1);
        q0 = known
            .iter()
            .map(|c| c % s)
            .min()
            .unwrap_or(0)
            .saturating_sub(2);
        q1 = (known.iter().map(|c| c % s).max().unwrap_or(s - 1) + 2).min(s - 1);
    }
    let (w, h) = ((r1 - r0 + 1) as u32 * px, (q1 - q0 + 1) as u32 * px);
    let mut img = image::RgbImage::new(w, h);
    let fill = |img: &mut image::RgbImage, r: usize, q: usize, c: [u8; 3], inset: u32| {
        if r < r0 || r > r1 || q < q0 || q > q1 {
            return;
        }
        for dy in inset..px - inset {
            for dx in inset..px - inset {
                img.put_pixel(
                    (r - r0) as u32 * px + dx,
                    (q - q0) as u32 * px + dy,
                    image::Rgb(c),
                );
            }
        }
    };
    for c in 0..s * s {
        let colour = match (occupancy.state[c], occupancy.near_obstacle[c]) {
            (CellState::Free, false) => [235, 235, 225],
            (CellState::Free, true) => [200, 200, 190],
            (CellState::Obstacle, _) => [60, 60, 70],
            (CellState::Unknown, _) => [130, 130, 130],
        };
        fill(&mut img, c / s, c % s, colour, 0);
    }
    for (_, object) in legs {
        if let Some(o) = object {
            for &(r, q) in &o.cells {
                fill(&mut img, r, q, [150, 60, 190], 0);
            }
            fill(
                &mut img,
                o.centre_cell.0,
                o.centre_cell.1,
                [220, 120, 255],
                px / 6,
            );
        }
    }
    for (p, _) in legs {
        for &(r, q) in &p.cells {
            fill(&mut img, r, q, [40, 110, 230], px / 4);
        }
    }
    for (p, _) in legs {
        if let (Some(&(r, q)), Some(&(er, eq))) = (p.cells.first(), p.cells.last()) {
            fill(&mut img, r, q, [30, 170, 60], 0);
            fill(&mut img, er, eq, [220, 40, 40], 0);
        }
    }
    if let Some((r, q)) = robot {
        fill(&mut img, r, q, [255, 150, 0], 0);
    }
    img
}
