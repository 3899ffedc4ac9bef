//! Saliency of the final view, and the pictures and GIFs of a preview.

use std::path::Path;

#[allow(unused_imports)]
use super::*;
use crate::vl::{DenseFeatures, VisionLanguage};
use crate::{Error, Result};

/// How much the query stands out in the very middle of a view: the mean [`saliency`] of the central quarter
/// of the grid in each direction (at least one patch; 2 × 2 of the household model's 8 × 8), so that the
/// score peaks when the object is straight ahead and discounts views that look like floor or wall.
pub(crate) fn centre_saliency(
    dense: &DenseFeatures,
    query: &[f32],
    negatives: &[Vec<f32>],
    logit_scale: f32,
) -> f32 {
    let sal = saliency(dense, query, negatives, logit_scale);
    let (gh, gw) = (dense.grid_h, dense.grid_w);
    let span = |n: usize| {
        let k = n.div_ceil(4).max(1);
        let lo = (n - k) / 2;
        lo..lo + k
    };
    let (mut sum, mut n) = (0.0, 0);
    for r in span(gh) {
        for c in span(gw) {
            sum += sal[r * gw + c];
            n += 1;
        }
    }
    sum / n.max(1) as f32
}

/// MaskCLIP-style saliency per patch: the softmax probability of the query against the negatives at the
/// model's logit scale, `[grid_h · grid_w]` row-major.
pub fn saliency(
    dense: &DenseFeatures,
    query: &[f32],
    negatives: &[Vec<f32>],
    logit_scale: f32,
) -> Vec<f32> {
    let d = dense.dim;
    dense
        .data
        .chunks_exact(d)
        .map(|f| {
            let dot = |e: &[f32]| f.iter().zip(e).map(|(a, b)| a * b).sum::<f32>();
            let sims: Vec<f32> = std::iter::once(dot(query))
                .chain(negatives.iter().map(|n| dot(n)))
                .collect();
            crate::query::joint_score(&sims, logit_scale)
        })
        .collect()
}

/// Bilinear upsampling of a `[gh, gw]` grid to `[h, w]` (patch centres at their pixel centres).
pub(crate) fn upsample_grid(grid: &[f32], gh: usize, gw: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0f32; h * w];
    for y in 0..h {
        let fy = ((y as f32 + 0.5) * gh as f32 / h as f32 - 0.5).clamp(0.0, (gh - 1) as f32);
        let (y0, ty) = (fy.floor() as usize, fy - fy.floor());
        let y1 = (y0 + 1).min(gh - 1);
        for x in 0..w {
            let fx = ((x as f32 + 0.5) * gw as f32 / w as f32 - 0.5).clamp(0.0, (gw - 1) as f32);
            let (x0, tx) = (fx.floor() as usize, fx - fx.floor());
            let x1 = (x0 + 1).min(gw - 1);
            let top = grid[y0 * gw + x0] * (1.0 - tx) + grid[y0 * gw + x1] * tx;
            let bottom = grid[y1 * gw + x0] * (1.0 - tx) + grid[y1 * gw + x1] * tx;
            out[y * w + x] = top * (1.0 - ty) + bottom * ty;
        }
    }
    out
}

/// The view with the saliency overlaid (viridis, opacity growing with saliency), scaled to `out_px`, next to
/// the plain view.
pub(crate) fn saliency_picture(
    rgb: &[f32],
    res: usize,
    saliency_grid: &[f32],
    gh: usize,
    gw: usize,
    out_px: u32,
) -> image::RgbImage {
    let view = crate::core::image::rgb_to_image(rgb, res, res);
    let view =
        image::imageops::resize(&view, out_px, out_px, image::imageops::FilterType::Triangle);
    let n = out_px as usize;
    let up = upsample_grid(saliency_grid, gh, gw, n, n);
    let mut overlay = view.clone();
    for (i, p) in overlay.pixels_mut().enumerate() {
        let s = up[i].clamp(0.0, 1.0);
        let c = crate::core::draw::colormap(s);
        let a = 0.25 + 0.5 * s;
        for k in 0..3 {
            p[k] = (p[k] as f32 * (1.0 - a) + c[k] as f32 * a).round() as u8;
        }
    }
    let mut out = image::RgbImage::from_pixel(2 * out_px + 8, out_px, image::Rgb([255, 255, 255]));
    image::imageops::overlay(&mut out, &view, 0, 0);
    image::imageops::overlay(&mut out, &overlay, out_px as i64 + 8, 0);
    out
}

/// One frame of a path preview: the rendered view (scaled to the top-down picture's height, at least
/// 192 px) beside the top-down picture, with a caption.
pub(crate) fn preview_frame(
    view: &image::RgbImage,
    topdown: &image::RgbImage,
    caption: &str,
) -> image::RgbImage {
    let h = topdown.height().max(192);
    let v = image::imageops::resize(view, h, h, image::imageops::FilterType::Triangle);
    let td = if topdown.height() == h {
        topdown.clone()
    } else {
        let w = (topdown.width() as f64 * h as f64 / topdown.height().max(1) as f64).round() as u32;
        image::imageops::resize(topdown, w.max(1), h, image::imageops::FilterType::Nearest)
    };
    let header = 18;
    let mut out =
        image::RgbImage::from_pixel(h + 8 + td.width(), h + header, image::Rgb([255, 255, 255]));
    image::imageops::overlay(&mut out, &v, 0, header as i64);
    image::imageops::overlay(&mut out, &td, h as i64 + 8, header as i64);
    crate::core::draw::draw_text(&mut out, 2, 3, caption, 2, [0, 0, 0]);
    out
}

/// Writes frames as a looping animated GIF, `delay_ms` per frame.
pub fn write_gif(frames: &[image::RgbImage], path: &Path, delay_ms: u32) -> Result<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    let gif_err = |e: image::ImageError| Error::Image {
        path: path.into(),
        msg: format!("cannot encode GIF: {e}"),
    };
    enc.set_repeat(Repeat::Infinite).map_err(gif_err)?;
    for f in frames {
        let rgba = image::DynamicImage::ImageRgb8(f.clone()).to_rgba8();
        let frame =
            image::Frame::from_parts(rgba, 0, 0, image::Delay::from_numer_denom_ms(delay_ms, 1));
        enc.encode_frame(frame).map_err(gif_err)?;
    }
    Ok(())
}

/// Dense features of RGB views `[3, res, res]` through `vl`.
pub(crate) fn dense_of(vl: &dyn VisionLanguage, rgb: &[f32], res: usize) -> Result<DenseFeatures> {
    Ok(vl.dense_frames(&[rgb], res, res)?.remove(0))
}
