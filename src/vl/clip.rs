//! CLIP (and MaskCLIP for dense features) as a vision-language backend.

use std::path::{Path, PathBuf};

use crate::core::error::{Error, Result};
use crate::models::clip::preprocess::{
    normalize_frame, preprocess_image, stack_pixels, ClipTokenizer,
};
use crate::models::clip::{normalize_rows, ClipConfig, ClipModel};

use super::{DenseFeatures, VisionLanguage, VlIdentity};

/// CLIP as a [`VisionLanguage`] backend: global embeddings with OpenAI's preprocessing (as Le-RNR-Map), dense
/// features by MaskCLIP at `dense_size × dense_size` input (the whole frame, no crop).
pub struct ClipVl {
    pub model: ClipModel,
    pub tokenizer: ClipTokenizer,
    /// Input side for dense features (a multiple of the patch size).
    pub dense_size: usize,
    identity: VlIdentity,
}

/// Frames per CLIP forward pass.
const CLIP_BATCH: usize = 8;

impl ClipVl {
    /// Loads `dir/model.safetensors` with `dir/config.json` (or the built-in ViT-B/32 config when absent) and
    /// the tokenizer (`tokenizer`, else `dir/tokenizer.json`).
    pub fn load(dir: &Path, tokenizer: Option<&Path>, dense_size: Option<usize>) -> Result<Self> {
        let weights = dir.join("model.safetensors");
        let config_path = dir.join("config.json");
        let config = if config_path.is_file() {
            ClipConfig::from_json_file(&config_path)?
        } else {
            ClipConfig::vit_b32()
        };
        let model = ClipModel::load(&weights, &config)?;
        let tok_path = tokenizer
            .map(PathBuf::from)
            .unwrap_or_else(|| dir.join("tokenizer.json"));
        let tokenizer = ClipTokenizer::from_file(&tok_path, config.max_position_embeddings)?;
        let dense_size = dense_size.unwrap_or(config.image_size);
        if dense_size == 0 || !dense_size.is_multiple_of(config.patch_size) {
            return Err(Error::Config(format!(
                "dense input size {dense_size} must be a positive multiple of the patch size {}",
                config.patch_size
            )));
        }
        let identity = VlIdentity {
            backend: "clip".into(),
            sha256: crate::core::fsutil::sha256_file(&weights)?,
            weights,
            dim: config.projection_dim,
            config_sha256: None,
            bridge: None,
        };
        Ok(ClipVl {
            model,
            tokenizer,
            dense_size,
            identity,
        })
    }

    fn embed_pixel_batches(&self, pixels: Vec<Vec<f32>>, size: usize) -> Result<Vec<Vec<f32>>> {
        let mut out = Vec::with_capacity(pixels.len());
        for chunk in pixels.chunks(CLIP_BATCH) {
            let t = stack_pixels(chunk, size, size)?;
            let e = normalize_rows(&self.model.embed_pixels(&t)?)?;
            out.extend(e.to_vec2::<f32>()?);
        }
        Ok(out)
    }
}

impl VisionLanguage for ClipVl {
    fn dim(&self) -> usize {
        self.model.config.projection_dim
    }

    fn identity(&self) -> &VlIdentity {
        &self.identity
    }

    fn embed_frames(
        &self,
        frames: &[&[f32]],
        height: usize,
        width: usize,
    ) -> Result<Vec<Vec<f32>>> {
        let size = self.model.config.image_size;
        let pixels = frames
            .iter()
            .map(|f| {
                preprocess_image(
                    &crate::core::image::rgb_to_image(f, height, width),
                    size as u32,
                )
            })
            .collect();
        self.embed_pixel_batches(pixels, size)
    }

    fn embed_images(&self, images: &[image::RgbImage]) -> Result<Vec<Vec<f32>>> {
        let size = self.model.config.image_size;
        let pixels = images
            .iter()
            .map(|im| preprocess_image(im, size as u32))
            .collect();
        self.embed_pixel_batches(pixels, size)
    }

    fn embed_texts(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>> {
        if let Some(i) = texts.iter().position(|t| t.trim().is_empty()) {
            return Err(Error::Input(format!("text {i} is empty")));
        }
        let ids = texts
            .iter()
            .map(|t| self.tokenizer.encode(t))
            .collect::<Result<Vec<_>>>()?;
        let e = normalize_rows(&self.model.embed_token_ids(&ids)?)?;
        Ok(e.to_vec2::<f32>()?)
    }

    fn dense_frames(
        &self,
        frames: &[&[f32]],
        height: usize,
        width: usize,
    ) -> Result<Vec<DenseFeatures>> {
        let s = self.dense_size;
        let d = self.dim();
        let mut out = Vec::with_capacity(frames.len());
        for chunk in frames.chunks(CLIP_BATCH) {
            let pixels: Vec<Vec<f32>> = chunk
                .iter()
                .map(|f| normalize_frame(f, height, width, s, s))
                .collect();
            let dense = self
                .model
                .dense_image_features(&stack_pixels(&pixels, s, s)?)?;
            let (b, gh, gw, _) = dense.dims4()?;
            let rows = normalize_rows(&dense.reshape((b * gh * gw, d))?)?;
            let flat = rows.flatten_all()?.to_vec1::<f32>()?;
            for i in 0..b {
                out.push(DenseFeatures {
                    grid_h: gh,
                    grid_w: gw,
                    dim: d,
                    data: flat[i * gh * gw * d..(i + 1) * gh * gw * d].to_vec(),
                });
            }
        }
        Ok(out)
    }
}
