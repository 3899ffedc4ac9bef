//! Pictures of a map: top-down score heatmaps.

use crate::core::draw::{colormap, draw_star, draw_text, text_width};

/// A top-down heatmap of per-cell scores (`[S·S]`, row-major `r·S + q`) over the observed area of a map:
/// image x ↔ map x (row index), image y ↔ map z (column index); unobserved cells dark grey; numbered stars on
/// `stars` (cells); a title and a colour bar with its range.
pub fn score_heatmap(
    map: &super::LatentMap,
    scores: &[f32],
    observed: &[u32],
    stars: &[(usize, usize)],
    title: &str,
) -> image::RgbImage {
    score_heatmap_framed(map, scores, observed, stars, title).0
}

/// Where cells are drawn in a [`score_heatmap`]: the first row and column shown, pixels per cell and the map's
/// top-left corner in the picture.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HeatmapFrame {
    r0: usize,
    q0: usize,
    px: u32,
    left: u32,
    top: u32,
}

impl HeatmapFrame {
    /// The picture point of a map point given in cells (`row + 0.5, column + 0.5` is a cell's centre).
    pub(crate) fn to_px(self, row: f64, col: f64) -> (f32, f32) {
        (
            self.left as f32 + ((row - self.r0 as f64) * self.px as f64) as f32,
            self.top as f32 + ((col - self.q0 as f64) * self.px as f64) as f32,
        )
    }

    /// Pixels per cell.
    pub(crate) fn px_per_cell(&self) -> u32 {
        self.px
    }
}

/// [`score_heatmap`] and where its cells are.
pub(crate) fn score_heatmap_framed(
    map: &super::LatentMap,
    scores: &[f32],
    observed: &[u32],
    stars: &[(usize, usize)],
    title: &str,
) -> (image::RgbImage, HeatmapFrame) {
    let s = map.grid.size_cells;
    let (mut r0, mut r1, mut q0, mut q1) = (s, 0, s, 0);
    for (cell, &n) in observed.iter().enumerate() {
        if n > 0 {
            let (r, q) = (cell / s, cell % s);
            r0 = r0.min(r);
            r1 = r1.max(r);
            q0 = q0.min(q);
            q1 = q1.max(q);
        }
    }
    if r0 > r1 {
        (r0, r1, q0, q1) = (0, s - 1, 0, s - 1);
    }
    let margin = 2;
    let (r0, q0) = (r0.saturating_sub(margin), q0.saturating_sub(margin));
    let (r1, q1) = ((r1 + margin).min(s - 1), (q1 + margin).min(s - 1));
    let (nw, nh) = ((r1 - r0 + 1) as u32, (q1 - q0 + 1) as u32);
    let px = (480 / nw.max(nh)).clamp(2, 16);
    let (mw, mh) = (nw * px, nh * px);
    let header = 24;
    let footer = 40;
    let width = mw.max(260) + 16;
    let mut img =
        image::RgbImage::from_pixel(width, header + mh + footer, image::Rgb([255, 255, 255]));
    let ox = (width - mw) / 2;
    let frame = HeatmapFrame {
        r0,
        q0,
        px,
        left: ox,
        top: header,
    };
    let max = scores.iter().cloned().fold(0f32, f32::max).max(1e-6);
    for q in q0..=q1 {
        for r in r0..=r1 {
            let cell = r * s + q;
            let color = if observed[cell] == 0 {
                [45, 45, 45]
            } else {
                colormap(scores[cell] / max)
            };
            for dy in 0..px {
                for dx in 0..px {
                    img.put_pixel(
                        ox + (r - r0) as u32 * px + dx,
                        header + (q - q0) as u32 * px + dy,
                        image::Rgb(color),
                    );
                }
            }
        }
    }
    for (i, &(r, q)) in stars.iter().enumerate() {
        if r < r0 || r > r1 || q < q0 || q > q1 {
            continue;
        }
        let cx = ox as f32 + ((r - r0) as f32 + 0.5) * px as f32;
        let cy = header as f32 + ((q - q0) as f32 + 0.5) * px as f32;
        let rad = (px as f32 * 1.5).max(7.0);
        draw_star(
            &mut img,
            cx,
            cy,
            rad,
            if i == 0 {
                [255, 60, 60]
            } else {
                [255, 255, 255]
            },
        );
        draw_text(
            &mut img,
            (cx + rad) as i64 + 1,
            (cy - rad) as i64,
            &format!("{}", i + 1),
            1,
            [255, 255, 255],
        );
    }
    let title: String = title.chars().take(((width - 8) / 6) as usize).collect();
    draw_text(&mut img, 4, 8, &title, 1, [0, 0, 0]);
    // colour bar
    let bar_y = header + mh + 8;
    let bar_w = width - 80;
    for x in 0..bar_w {
        let c = colormap(x as f32 / (bar_w - 1) as f32);
        for y in 0..10 {
            img.put_pixel(40 + x, bar_y + y, image::Rgb(c));
        }
    }
    draw_text(&mut img, 40, (bar_y + 14) as i64, "0", 1, [0, 0, 0]);
    let hi = format!("{max:.2}");
    draw_text(
        &mut img,
        (40 + bar_w - text_width(&hi, 1)) as i64,
        (bar_y + 14) as i64,
        &hi,
        1,
        [0, 0, 0],
    );
    draw_text(&mut img, 4, bar_y as i64 + 2, "SCORE", 1, [0, 0, 0]);
    let axes = "X RIGHT, Z DOWN (MAP FRAME)";
    draw_text(
        &mut img,
        ((width - text_width(axes, 1)) / 2) as i64,
        (bar_y + 14) as i64,
        axes,
        1,
        [90, 90, 90],
    );
    (img, frame)
}
