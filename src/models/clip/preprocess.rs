//! CLIP's inputs: the BPE tokenizer (through the `tokenizers` crate and a CLIP `tokenizer.json`) and OpenAI's
//! image preprocessing (bicubic resize of the short side, centre crop, CLIP mean/std).

use std::path::Path;

use candle_core::{Device, Tensor};

use super::{CLIP_EOT, CLIP_SOT};
use crate::core::error::{Error, Result};

/// OpenAI CLIP's per-channel normalisation.
pub const CLIP_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
pub const CLIP_STD: [f32; 3] = [0.268_629_54, 0.261_302_6, 0.275_777_1];

/// The CLIP BPE tokenizer with a 77-token context.
pub struct ClipTokenizer {
    inner: tokenizers::Tokenizer,
    context: usize,
}

impl ClipTokenizer {
    /// Loads a CLIP `tokenizer.json`; checks it has CLIP's start and end tokens.
    pub fn from_file(path: &Path, context: usize) -> Result<Self> {
        let bad = |msg: String| Error::Weights {
            path: path.into(),
            msg,
        };
        if !path.is_file() {
            return Err(bad("tokenizer file not found".into()));
        }
        let inner = tokenizers::Tokenizer::from_file(path)
            .map_err(|e| bad(format!("not a tokenizer.json: {e}")))?;
        for (tok, id) in [("<|startoftext|>", CLIP_SOT), ("<|endoftext|>", CLIP_EOT)] {
            if inner.token_to_id(tok) != Some(id) {
                return Err(bad(format!(
                    "not a CLIP tokenizer: '{tok}' should have id {id}"
                )));
            }
        }
        Ok(ClipTokenizer { inner, context })
    }

    /// Token ids of one text: start token, BPE tokens, end token; truncated to the context with the end token
    /// kept (OpenAI's `truncate=True`). Not padded.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        let enc = self
            .inner
            .encode(text, true)
            .map_err(|e| Error::Tokenizer(format!("cannot tokenize '{text}': {e}")))?;
        let mut ids = enc.get_ids().to_vec();
        if ids.first() != Some(&CLIP_SOT) {
            ids.insert(0, CLIP_SOT);
        }
        if ids.last() != Some(&CLIP_EOT) {
            ids.push(CLIP_EOT);
        }
        if ids.len() > self.context {
            ids.truncate(self.context);
            ids[self.context - 1] = CLIP_EOT;
        }
        Ok(ids)
    }

    /// Ids zero-padded to the context length (`clip.tokenize`'s layout).
    pub fn encode_padded(&self, text: &str) -> Result<Vec<u32>> {
        let mut ids = self.encode(text)?;
        ids.resize(self.context, 0);
        Ok(ids)
    }
}

/// OpenAI's CLIP preprocessing of an RGB image to pixel values `[3, size, size]`: Pillow-style bicubic resize
/// of the short side to `size` (the long side truncated, as torchvision), centre crop, `/255`, CLIP mean/std.
pub fn preprocess_image(img: &image::RgbImage, size: u32) -> Vec<f32> {
    let (w, h) = img.dimensions();
    // torchvision's `Resize(size)`: the long side is `int(size · long / short)`, truncated, not rounded
    // (451 × 300 → 336 × 224, not 337).
    // (`.max(size)` only guards the arithmetic: long ≥ short already makes it at least `size`.)
    let long_side =
        |long: u32, short: u32| ((long as u64 * size as u64 / short as u64) as u32).max(size);
    let (nw, nh) = if w <= h {
        (size, long_side(h, w))
    } else {
        (long_side(w, h), size)
    };
    let resized = if (nw, nh) == (w, h) {
        img.clone()
    } else {
        crate::core::image::resize_bicubic_pil(img, nw, nh)
    };
    // torchvision's `CenterCrop`: `int(round((h - size) / 2))` with Python's round, halves to even.
    let top = ((nh - size) as f64 / 2.0).round_ties_even() as u32;
    let left = ((nw - size) as f64 / 2.0).round_ties_even() as u32;
    let n = (size * size) as usize;
    let mut out = vec![0f32; 3 * n];
    for y in 0..size {
        for x in 0..size {
            let p = resized.get_pixel(left + x, top + y);
            let i = (y * size + x) as usize;
            for c in 0..3 {
                out[c * n + i] = (p[c] as f32 / 255.0 - CLIP_MEAN[c]) / CLIP_STD[c];
            }
        }
    }
    out
}

/// Pixel values of a float image `[3, H, W]` in [0, 1] (a frame or a render) at `width × height`: bilinear
/// resize (no crop; dense features keep the whole view), CLIP mean/std.
pub fn normalize_frame(
    rgb: &[f32],
    height: usize,
    width: usize,
    out_h: usize,
    out_w: usize,
) -> Vec<f32> {
    let mut v = crate::core::image::resize_bilinear(rgb, 3, height, width, out_h, out_w);
    let n = out_h * out_w;
    for c in 0..3 {
        for x in &mut v[c * n..(c + 1) * n] {
            *x = (*x - CLIP_MEAN[c]) / CLIP_STD[c];
        }
    }
    v
}

/// Stacks planar images into a `[B, 3, H, W]` tensor.
pub fn stack_pixels(images: &[Vec<f32>], h: usize, w: usize) -> Result<Tensor> {
    let flat: Vec<f32> = images.iter().flat_map(|v| v.iter().copied()).collect();
    Ok(Tensor::from_vec(
        flat,
        (images.len(), 3, h, w),
        &Device::Cpu,
    )?)
}
