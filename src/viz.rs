//! Colours for pictures meant for people.

/// A perceptually ordered colour map (approximation of viridis) for `t ∈ [0, 1]`.
pub fn colormap(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - i as f32;
    let mut out = [0u8; 3];
    for c in 0..3 {
        out[c] = (STOPS[i][c] * (1.0 - f) + STOPS[i + 1][c] * f).round() as u8;
    }
    out
}

/// Tiles images into a grid (row-major, `cols` per row), each scaled by nearest neighbour to `cell × cell`
/// pixels, with a `gap`-pixel white border.
pub fn contact_sheet(
    images: &[image::RgbImage],
    cols: usize,
    cell: u32,
    gap: u32,
) -> image::RgbImage {
    let cols = cols.max(1);
    let rows = images.len().div_ceil(cols);
    let w = cols as u32 * (cell + gap) + gap;
    let h = rows as u32 * (cell + gap) + gap;
    let mut sheet = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    for (i, img) in images.iter().enumerate() {
        let scaled = image::imageops::resize(img, cell, cell, image::imageops::FilterType::Nearest);
        let x = gap + (i % cols) as u32 * (cell + gap);
        let y = gap + (i / cols) as u32 * (cell + gap);
        image::imageops::overlay(&mut sheet, &scaled, x as i64, y as i64);
    }
    sheet
}
