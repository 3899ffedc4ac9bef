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

/// 5 × 7 bitmap glyphs (rows top to bottom, bit 4 = leftmost column) for labels on pictures.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        ',' => [0, 0, 0, 0, 0x0C, 0x04, 0x08],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '/' => [0x01, 0x01, 0x02, 0x04, 0x08, 0x10, 0x10],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '"' | '\'' => [0x0A, 0x0A, 0, 0, 0, 0, 0],
        '?' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0, 0x04],
        '!' => [0x04, 0x04, 0x04, 0x04, 0x04, 0, 0x04],
        '#' => [0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        _ => [0; 7],
    }
}

/// Draws `text` with its top-left corner at `(x, y)`, each font pixel `scale × scale`.
pub fn draw_text(
    img: &mut image::RgbImage,
    x: i64,
    y: i64,
    text: &str,
    scale: u32,
    color: [u8; 3],
) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    for (i, c) in text.chars().enumerate() {
        let g = glyph(c);
        let gx = x + i as i64 * 6 * scale as i64;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (0x10 >> col) == 0 {
                    continue;
                }
                for dy in 0..scale as i64 {
                    for dx in 0..scale as i64 {
                        let px = gx + col as i64 * scale as i64 + dx;
                        let py = y + row as i64 * scale as i64 + dy;
                        if px >= 0 && py >= 0 && px < w && py < h {
                            img.put_pixel(px as u32, py as u32, image::Rgb(color));
                        }
                    }
                }
            }
        }
    }
}

/// Width in pixels of `text` drawn by [`draw_text`].
pub(crate) fn text_width(text: &str, scale: u32) -> u32 {
    (text.chars().count() as u32 * 6).saturating_sub(1) * scale
}

/// A filled five-pointed star of outer radius `r` at `(cx, cy)` with a dark outline.
pub(crate) fn draw_star(img: &mut image::RgbImage, cx: f32, cy: f32, r: f32, color: [u8; 3]) {
    let pts: Vec<(f32, f32)> = (0..10)
        .map(|i| {
            let a = std::f32::consts::PI * (i as f32) / 5.0 - std::f32::consts::FRAC_PI_2;
            let rad = if i % 2 == 0 { r } else { r * 0.45 };
            (cx + rad * a.cos(), cy + rad * a.sin())
        })
        .collect();
    let inside = |x: f32, y: f32, pts: &[(f32, f32)]| {
        let mut c = false;
        let mut j = pts.len() - 1;
        for i in 0..pts.len() {
            let (xi, yi) = pts[i];
            let (xj, yj) = pts[j];
            if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
                c = !c;
            }
            j = i;
        }
        c
    };
    let outer: Vec<(f32, f32)> = pts
        .iter()
        .map(|(x, y)| (cx + (x - cx) * 1.35, cy + (y - cy) * 1.35))
        .collect();
    let (x0, x1) = (
        (cx - 1.4 * r).floor().max(0.0) as u32,
        ((cx + 1.4 * r).ceil() as u32).min(img.width()),
    );
    let (y0, y1) = (
        (cy - 1.4 * r).floor().max(0.0) as u32,
        ((cy + 1.4 * r).ceil() as u32).min(img.height()),
    );
    for y in y0..y1 {
        for x in x0..x1 {
            let (fx, fy) = (x as f32 + 0.5, y as f32 + 0.5);
            if inside(fx, fy, &pts) {
                img.put_pixel(x, y, image::Rgb(color));
            } else if inside(fx, fy, &outer) {
                img.put_pixel(x, y, image::Rgb([0, 0, 0]));
            }
        }
    }
}

/// A line from `a` to `b` (picture pixels), `thickness` pixels wide.
pub(crate) fn draw_line(
    img: &mut image::RgbImage,
    a: (f32, f32),
    b: (f32, f32),
    thickness: u32,
    color: [u8; 3],
) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    let t = thickness.max(1) as i64;
    for k in 0..=steps {
        let f = k as f32 / steps as f32;
        let x = (a.0 + f * (b.0 - a.0)).round() as i64 - t / 2;
        let y = (a.1 + f * (b.1 - a.1)).round() as i64 - t / 2;
        for dy in 0..t {
            for dx in 0..t {
                let (px, py) = (x + dx, y + dy);
                if px >= 0 && py >= 0 && px < img.width() as i64 && py < img.height() as i64 {
                    img.put_pixel(px as u32, py as u32, image::Rgb(color));
                }
            }
        }
    }
}

/// An arrow from `from` along the unit direction `dir` (picture axes), `length` pixels, with a head.
pub(crate) fn draw_arrow(
    img: &mut image::RgbImage,
    from: (f32, f32),
    dir: (f32, f32),
    length: f32,
    thickness: u32,
    color: [u8; 3],
) {
    let tip = (from.0 + dir.0 * length, from.1 + dir.1 * length);
    draw_line(img, from, tip, thickness, color);
    let head = (length * 0.4).max(4.0);
    for side in [-1.0f32, 1.0] {
        // The head's two strokes, 30° off the shaft.
        let (c, s) = (0.866f32, 0.5 * side);
        let back = (-(dir.0 * c - dir.1 * s), -(dir.0 * s + dir.1 * c));
        draw_line(
            img,
            tip,
            (tip.0 + back.0 * head, tip.1 + back.1 * head),
            thickness,
            color,
        );
    }
}
