//! Image resampling with PyTorch's arithmetic, and PNG output.

use std::path::Path;

use crate::core::error::{Error, Result};

/// The longest side, in pixels, of an image lernr decodes or a camera it accepts (intrinsics, frames, pictures,
/// textures). A header claiming more is refused before any pixel buffer is allocated.
pub const MAX_IMAGE_SIDE_PX: u32 = 16_384;
/// The most pixels (width × height) of an image lernr decodes: 64 Mpx, 16 times a 4K frame.
pub const MAX_IMAGE_PIXELS: u64 = 1 << 26;

/// Checks a claimed image size against [`MAX_IMAGE_SIDE_PX`] and [`MAX_IMAGE_PIXELS`]; the error says what was
/// claimed and the limit.
pub fn check_image_size(width: u64, height: u64) -> std::result::Result<(), String> {
    if width > MAX_IMAGE_SIDE_PX as u64
        || height > MAX_IMAGE_SIDE_PX as u64
        || width * height > MAX_IMAGE_PIXELS
    {
        return Err(format!(
            "the image claims {width}x{height} pixels; lernr reads images of at most {MAX_IMAGE_SIDE_PX} \
             pixels a side and {MAX_IMAGE_PIXELS} pixels in all"
        ));
    }
    Ok(())
}

/// Opens and decodes an image file (format guessed from its bytes), refusing a header that claims more than
/// [`check_image_size`] allows before any pixel is decoded; the decoder's own allocations are capped to the
/// same size. Errors are messages that say what failed (the caller names the file).
pub fn open_image(path: &Path) -> std::result::Result<image::DynamicImage, String> {
    open_image_checked(path, |_, _| Ok(()))
}

/// [`open_image`], with `check(width, height)` run on the header's size before any pixel is decoded (a frame of
/// the wrong size is refused without decoding it).
pub(crate) fn open_image_checked(
    path: &Path,
    check: impl FnOnce(u32, u32) -> std::result::Result<(), String>,
) -> std::result::Result<image::DynamicImage, String> {
    let reader = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| format!("cannot read the image: {e}"))?;
    decode_checked(reader, check)
}

/// [`open_image`] for an image held in memory (an upload): the format guessed from the bytes, the same size limits.
pub fn decode_image(bytes: &[u8]) -> std::result::Result<image::DynamicImage, String> {
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| format!("cannot read the image: {e}"))?;
    decode_checked(reader, |_, _| Ok(()))
}

fn decode_checked<R: std::io::BufRead + std::io::Seek>(
    reader: image::ImageReader<R>,
    check: impl FnOnce(u32, u32) -> std::result::Result<(), String>,
) -> std::result::Result<image::DynamicImage, String> {
    use image::ImageDecoder;
    if reader.format().is_none() {
        return Err("not an image lernr reads (PNG, JPEG or GIF)".into());
    }
    let mut decoder = reader
        .into_decoder()
        .map_err(|e| format!("cannot decode the image: {e}"))?;
    let (w, h) = decoder.dimensions();
    check_image_size(w as u64, h as u64)?;
    check(w, h)?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE_PX);
    limits.max_image_height = Some(MAX_IMAGE_SIDE_PX);
    // Eight 16-bit channels of the largest image: room for any colour type and the decoder's scratch.
    limits.max_alloc = Some(MAX_IMAGE_PIXELS * 16);
    decoder
        .set_limits(limits)
        .map_err(|e| format!("cannot decode the image: {e}"))?;
    image::DynamicImage::from_decoder(decoder).map_err(|e| format!("cannot decode the image: {e}"))
}

/// An image encoded as PNG in memory.
pub fn png_bytes<P, C>(img: &image::ImageBuffer<P, C>) -> Vec<u8>
where
    P: image::Pixel + image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .expect("PNG encoding into memory does not fail for 8-bit RGB(A)");
    out.into_inner()
}

/// Source taps of PyTorch's bilinear resize (`align_corners = False`, no antialiasing) along one axis:
/// for each output index, `(i0, i1, w0, w1)`.
pub(crate) fn bilinear_taps(in_len: usize, out_len: usize) -> Vec<(usize, usize, f32, f32)> {
    let scale = in_len as f32 / out_len as f32;
    (0..out_len)
        .map(|o| {
            let src = ((o as f32 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (src.floor() as usize).min(in_len - 1);
            let i1 = (i0 + 1).min(in_len - 1);
            let w1 = src - i0 as f32;
            (i0, i1, 1.0 - w1, w1)
        })
        .collect()
}

/// Bilinear resize of a `[C, H, W]` f32 image to `[C, out_h, out_w]`, exactly as
/// `torch.nn.functional.interpolate(mode="bilinear", align_corners=False, antialias=False)`
/// (torchvision's tensor `resize` without antialiasing, which RNR-Map uses).
pub fn resize_bilinear(
    data: &[f32],
    channels: usize,
    height: usize,
    width: usize,
    out_h: usize,
    out_w: usize,
) -> Vec<f32> {
    if out_h == height && out_w == width {
        return data.to_vec();
    }
    let ty = bilinear_taps(height, out_h);
    let tx = bilinear_taps(width, out_w);
    let mut out = vec![0f32; channels * out_h * out_w];
    for c in 0..channels {
        let plane = &data[c * height * width..(c + 1) * height * width];
        for (oy, &(y0, y1, h0, h1)) in ty.iter().enumerate() {
            for (ox, &(x0, x1, w0, w1)) in tx.iter().enumerate() {
                let v = h0 * (w0 * plane[y0 * width + x0] + w1 * plane[y0 * width + x1])
                    + h1 * (w0 * plane[y1 * width + x0] + w1 * plane[y1 * width + x1]);
                out[c * out_h * out_w + oy * out_w + ox] = v;
            }
        }
    }
    out
}

/// Bilinear resize of a depth image `[H, W]` (metres, 0 = no reading) like [`resize_bilinear`], except that an
/// output pixel is 0 (no reading) when any source pixel with non-zero weight has no reading: missing depth is
/// never blended into valid depth.
pub fn resize_depth(
    depth_m: &[f32],
    height: usize,
    width: usize,
    out_h: usize,
    out_w: usize,
) -> Vec<f32> {
    let ty = bilinear_taps(height, out_h);
    let tx = bilinear_taps(width, out_w);
    let mut out = vec![0f32; out_h * out_w];
    for (oy, &(y0, y1, h0, h1)) in ty.iter().enumerate() {
        for (ox, &(x0, x1, w0, w1)) in tx.iter().enumerate() {
            let taps = [
                (depth_m[y0 * width + x0], h0 * w0),
                (depth_m[y0 * width + x1], h0 * w1),
                (depth_m[y1 * width + x0], h1 * w0),
                (depth_m[y1 * width + x1], h1 * w1),
            ];
            if taps.iter().any(|&(d, w)| w > 0.0 && d <= 0.0) {
                continue;
            }
            out[oy * out_w + ox] =
                h0 * (w0 * taps[0].0 + w1 * taps[1].0) + h1 * (w0 * taps[2].0 + w1 * taps[3].0);
        }
    }
    out
}

/// An 8-bit RGB image from a `[3, H, W]` f32 image in [0, 1] (clamped, rounded).
pub fn rgb_to_image(data: &[f32], height: usize, width: usize) -> image::RgbImage {
    let plane = height * width;
    image::RgbImage::from_fn(width as u32, height as u32, |x, y| {
        let i = y as usize * width + x as usize;
        let px = |c: usize| (data[c * plane + i].clamp(0.0, 1.0) * 255.0).round() as u8;
        image::Rgb([px(0), px(1), px(2)])
    })
}

/// A `[3, H, W]` f32 image in [0, 1] from an 8-bit RGB image (the inverse of [`rgb_to_image`]).
pub fn image_to_rgb(img: &image::RgbImage) -> Vec<f32> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let plane = w * h;
    let mut out = vec![0f32; 3 * plane];
    for (i, p) in img.pixels().enumerate() {
        for c in 0..3 {
            out[c * plane + i] = p[c] as f32 / 255.0;
        }
    }
    out
}

/// A picture resized (triangle filter, aspect not kept) to `side × side` as a `[3, side, side]` f32 image in
/// [0, 1]: what the networks take as a square input.
pub fn square_rgb(img: &image::RgbImage, side: usize) -> Vec<f32> {
    let side = side as u32;
    let resized = image::imageops::resize(img, side, side, image::imageops::FilterType::Triangle);
    image_to_rgb(&resized)
}

/// Saves a `[3, H, W]` f32 image in [0, 1] as an 8-bit PNG.
pub fn save_rgb_png(path: &Path, data: &[f32], height: usize, width: usize) -> Result<()> {
    rgb_to_image(data, height, width)
        .save(path)
        .map_err(|e| image_error(path, e))
}

/// Saves a depth image `[H, W]` in metres as a 16-bit PNG with `depth_scale` units per metre (0 = no reading).
pub fn save_depth_png(
    path: &Path,
    depth_m: &[f32],
    height: usize,
    width: usize,
    depth_scale: f64,
) -> Result<()> {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(
        width as u32,
        height as u32,
        |x, y| {
            let d = depth_m[y as usize * width + x as usize] as f64 * depth_scale;
            image::Luma([d.round().clamp(0.0, u16::MAX as f64) as u16])
        },
    );
    img.save(path).map_err(|e| image_error(path, e))
}

/// Saves depth in metres as an 8-bit colour-mapped PNG for people (near = bright yellow, far = dark blue,
/// `max_depth_m` and beyond = darkest).
pub fn save_depth_preview_png(
    path: &Path,
    depth_m: &[f32],
    height: usize,
    width: usize,
    max_depth_m: f32,
) -> Result<()> {
    depth_preview(depth_m, height, width, max_depth_m)
        .save(path)
        .map_err(|e| image_error(path, e))
}

/// Depth in metres as a colour-mapped picture, as [`save_depth_preview_png`] writes it.
pub fn depth_preview(
    depth_m: &[f32],
    height: usize,
    width: usize,
    max_depth_m: f32,
) -> image::RgbImage {
    image::RgbImage::from_fn(width as u32, height as u32, |x, y| {
        let t = (depth_m[y as usize * width + x as usize] / max_depth_m).clamp(0.0, 1.0);
        image::Rgb(crate::core::draw::colormap(1.0 - t))
    })
}

/// PyTorch's `interpolate(mode="bicubic", align_corners=False)` of a planar `[C, H, W]` image (A = −0.75,
/// border-clamped taps), as used to resize CLIP's positional embeddings.
pub(crate) fn resize_bicubic_torch(
    data: &[f32],
    channels: usize,
    h: usize,
    w: usize,
    out_h: usize,
    out_w: usize,
) -> Vec<f32> {
    const A: f32 = -0.75;
    let cc1 = |x: f32| ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let cc2 = |x: f32| ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A;
    let taps = |inp: usize, out: usize| -> Vec<(isize, [f32; 4])> {
        let scale = inp as f32 / out as f32;
        (0..out)
            .map(|o| {
                let real = (o as f32 + 0.5) * scale - 0.5;
                let i0 = real.floor();
                let t = real - i0;
                (
                    i0 as isize,
                    [cc2(t + 1.0), cc1(t), cc1(1.0 - t), cc2(2.0 - t)],
                )
            })
            .collect()
    };
    let (ty, tx) = (taps(h, out_h), taps(w, out_w));
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    let mut out = vec![0f32; channels * out_h * out_w];
    for c in 0..channels {
        let plane = &data[c * h * w..(c + 1) * h * w];
        for (oy, (y0, wy)) in ty.iter().enumerate() {
            for (ox, (x0, wx)) in tx.iter().enumerate() {
                let mut rows = [0f32; 4];
                for (k, r) in rows.iter_mut().enumerate() {
                    let y = clamp(y0 - 1 + k as isize, h);
                    let row = &plane[y * w..(y + 1) * w];
                    *r = (0..4)
                        .map(|j| row[clamp(x0 - 1 + j as isize, w)] * wx[j])
                        .sum();
                }
                out[(c * out_h + oy) * out_w + ox] = (0..4).map(|k| rows[k] * wy[k]).sum();
            }
        }
    }
    out
}

/// Pillow's `Image.resize(..., BICUBIC)` of an 8-bit RGB image: separable bicubic (a = −0.5) with the support
/// widened by the downscaling factor (antialiasing), horizontal pass then vertical, rounded to 8 bits after each
/// pass as Pillow does. Returns the resized image.
pub(crate) fn resize_bicubic_pil(img: &image::RgbImage, out_w: u32, out_h: u32) -> image::RgbImage {
    fn kernel(x: f64) -> f64 {
        const A: f64 = -0.5;
        let x = x.abs();
        if x < 1.0 {
            ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
        } else if x < 2.0 {
            (((x - 5.0) * x + 8.0) * x - 4.0) * A
        } else {
            0.0
        }
    }
    fn coeffs(inp: u32, out: u32) -> Vec<(usize, Vec<f64>)> {
        let scale = inp as f64 / out as f64;
        let filterscale = scale.max(1.0);
        let support = 2.0 * filterscale;
        (0..out)
            .map(|i| {
                let center = (i as f64 + 0.5) * scale;
                let xmin = ((center - support + 0.5).floor().max(0.0)) as usize;
                let xmax = ((center + support + 0.5).floor() as usize).min(inp as usize);
                let mut ws: Vec<f64> = (xmin..xmax)
                    .map(|j| kernel((j as f64 - center + 0.5) / filterscale))
                    .collect();
                let total: f64 = ws.iter().sum();
                if total != 0.0 {
                    ws.iter_mut().for_each(|v| *v /= total);
                }
                (xmin, ws)
            })
            .collect()
    }
    let (w, h) = img.dimensions();
    let ch = coeffs(w, out_w);
    let cv = coeffs(h, out_h);
    let round8 = |v: f64| v.round().clamp(0.0, 255.0) as u8;
    let horiz = image::RgbImage::from_fn(out_w, h, |x, y| {
        let (x0, ws) = &ch[x as usize];
        let mut acc = [0f64; 3];
        for (k, wv) in ws.iter().enumerate() {
            let p = img.get_pixel((x0 + k) as u32, y);
            for c in 0..3 {
                acc[c] += wv * p[c] as f64;
            }
        }
        image::Rgb([round8(acc[0]), round8(acc[1]), round8(acc[2])])
    });
    image::RgbImage::from_fn(out_w, out_h, |x, y| {
        let (y0, ws) = &cv[y as usize];
        let mut acc = [0f64; 3];
        for (k, wv) in ws.iter().enumerate() {
            let p = horiz.get_pixel(x, (y0 + k) as u32);
            for c in 0..3 {
                acc[c] += wv * p[c] as f64;
            }
        }
        image::Rgb([round8(acc[0]), round8(acc[1]), round8(acc[2])])
    })
}

pub(crate) fn image_error(path: &Path, e: image::ImageError) -> Error {
    match e {
        image::ImageError::IoError(source) => Error::io(path, source),
        other => Error::Image {
            path: path.into(),
            msg: other.to_string(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halving_is_a_2x2_mean() {
        let data: Vec<f32> = (0..16).map(|v| v as f32).collect();
        let out = resize_bilinear(&data, 1, 4, 4, 2, 2);
        assert_eq!(out, vec![2.5, 4.5, 10.5, 12.5]);
    }

    #[test]
    fn depth_holes_are_not_blended() {
        let mut d = vec![2.0f32; 16];
        d[0] = 0.0;
        let out = resize_depth(&d, 4, 4, 2, 2);
        assert_eq!(out, vec![0.0, 2.0, 2.0, 2.0]);
    }
}
