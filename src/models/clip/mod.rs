//! CLIP (ViT image tower and causal text transformer), reimplemented in candle, loading Hugging Face
//! `CLIPModel` safetensors (`vision_model.*`, `text_model.*`, `visual_projection`, `text_projection`): the
//! naming of the real `openai/clip-vit-base-patch32` / `-patch16` files.
//!
//! Besides the pooled embeddings, [`ClipModel::dense_image_features`] computes MaskCLIP dense features (the
//! official variant): blocks `0..L-1` as usual; in the last block the value path replaces attention
//! (`out_proj(v_proj(ln_1(x)))`), then `+ x`, then `+ mlp(ln_2(·))`; then `post_layernorm` on every token and the
//! visual projection; patch tokens only. Inputs of any size work: the positional embeddings are resized
//! bicubically (`align_corners = False`) to the patch grid, the class position unchanged.
//!
//! The text tower is causal and is read at the end token, so tokens after it cannot change the output:
//! [`ClipModel::embed_token_ids`] only computes up to each batch's last end token.

use std::path::Path;

use candle_core::{DType, Device, Module, Tensor, D};
use candle_nn::{layer_norm, LayerNorm, VarBuilder};
use serde::{Deserialize, Serialize};

use crate::core::error::{Error, Result};

pub mod preprocess;
mod vision;

use crate::kernels::linear::{Activation, FastLinear, WeightLayout};

/// One transformer tower.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipTowerConfig {
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
}

/// CLIP configuration (Hugging Face `CLIPConfig` fields).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipConfig {
    /// Joint embedding size (`projection_dim`).
    pub projection_dim: usize,
    pub vision: ClipTowerConfig,
    pub text: ClipTowerConfig,
    /// Training image side, pixels.
    pub image_size: usize,
    pub patch_size: usize,
    /// Text context length (77).
    pub max_position_embeddings: usize,
    pub vocab_size: usize,
    pub activation: Activation,
    pub layer_norm_eps: f64,
}

impl ClipConfig {
    /// OpenAI ViT-B/32.
    pub fn vit_b32() -> Self {
        ClipConfig {
            projection_dim: 512,
            vision: ClipTowerConfig {
                hidden_size: 768,
                intermediate_size: 3072,
                num_hidden_layers: 12,
                num_attention_heads: 12,
            },
            text: ClipTowerConfig {
                hidden_size: 512,
                intermediate_size: 2048,
                num_hidden_layers: 12,
                num_attention_heads: 8,
            },
            image_size: 224,
            patch_size: 32,
            max_position_embeddings: 77,
            vocab_size: 49408,
            activation: Activation::QuickGelu,
            layer_norm_eps: 1e-5,
        }
    }

    /// OpenAI ViT-B/16.
    pub fn vit_b16() -> Self {
        ClipConfig {
            patch_size: 16,
            ..Self::vit_b32()
        }
    }

    /// Reads a Hugging Face `config.json` (`projection_dim`, `text_config`, `vision_config`); also accepts a
    /// file whose `hf_config` entry holds those fields (lernr's fixture layout). Missing fields default to
    /// ViT-B/32's, as in Hugging Face.
    pub fn from_json_file(path: &Path) -> Result<Self> {
        let bad = |msg: String| Error::Weights {
            path: path.into(),
            msg,
        };
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(format!("invalid JSON: {e}")))?;
        if let Some(inner) = v.get("hf_config") {
            v = inner.clone();
        }
        let base = Self::vit_b32();
        let get = |obj: &serde_json::Value, key: &str, default: usize| -> usize {
            obj.get(key)
                .and_then(|x| x.as_u64())
                .map(|x| x as usize)
                .unwrap_or(default)
        };
        let tower = |obj: Option<&serde_json::Value>, d: &ClipTowerConfig| -> ClipTowerConfig {
            let empty = serde_json::Value::Null;
            let o = obj.unwrap_or(&empty);
            ClipTowerConfig {
                hidden_size: get(o, "hidden_size", d.hidden_size),
                intermediate_size: get(o, "intermediate_size", d.intermediate_size),
                num_hidden_layers: get(o, "num_hidden_layers", d.num_hidden_layers),
                num_attention_heads: get(o, "num_attention_heads", d.num_attention_heads),
            }
        };
        let vc = v.get("vision_config");
        let tc = v.get("text_config");
        let act = tc
            .and_then(|t| t.get("hidden_act"))
            .and_then(|a| a.as_str())
            .unwrap_or("quick_gelu");
        let activation = match act {
            "quick_gelu" => Activation::QuickGelu,
            "gelu" => Activation::Gelu,
            other => {
                return Err(bad(format!(
                    "unsupported hidden_act '{other}' (expected quick_gelu or gelu)"
                )))
            }
        };
        let empty = serde_json::Value::Null;
        let cfg = ClipConfig {
            projection_dim: get(&v, "projection_dim", base.projection_dim),
            vision: tower(vc, &base.vision),
            text: tower(tc, &base.text),
            image_size: get(vc.unwrap_or(&empty), "image_size", base.image_size),
            patch_size: get(vc.unwrap_or(&empty), "patch_size", base.patch_size),
            max_position_embeddings: get(
                tc.unwrap_or(&empty),
                "max_position_embeddings",
                base.max_position_embeddings,
            ),
            vocab_size: get(tc.unwrap_or(&empty), "vocab_size", base.vocab_size),
            activation,
            layer_norm_eps: tc
                .and_then(|t| t.get("layer_norm_eps"))
                .and_then(|x| x.as_f64())
                .unwrap_or(1e-5),
        };
        for (name, t) in [("vision", &cfg.vision), ("text", &cfg.text)] {
            if t.num_attention_heads == 0 || t.hidden_size % t.num_attention_heads != 0 {
                return Err(bad(format!(
                    "{name} hidden_size {} is not divisible by {} heads",
                    t.hidden_size, t.num_attention_heads
                )));
            }
        }
        Ok(cfg)
    }

    /// Patch grid side at the training resolution.
    pub fn grid_size(&self) -> usize {
        self.image_size / self.patch_size
    }
}

#[derive(Debug, Clone)]
struct Attention {
    q: FastLinear,
    k: FastLinear,
    v: FastLinear,
    out: FastLinear,
    heads: usize,
    head_dim: usize,
}

impl Attention {
    fn new(vb: VarBuilder, c: &ClipTowerConfig, layout: WeightLayout) -> candle_core::Result<Self> {
        let h = c.hidden_size;
        Ok(Attention {
            q: FastLinear::new(vb.pp("q_proj"), h, h, true, layout)?,
            k: FastLinear::new(vb.pp("k_proj"), h, h, true, layout)?,
            v: FastLinear::new(vb.pp("v_proj"), h, h, true, layout)?,
            out: FastLinear::new(vb.pp("out_proj"), h, h, true, layout)?,
            heads: c.num_attention_heads,
            head_dim: h / c.num_attention_heads,
        })
    }

    fn forward(&self, x: &Tensor, causal_mask: Option<&Tensor>) -> candle_core::Result<Tensor> {
        let (b, n, h) = x.dims3()?;
        let split = |t: Tensor| -> candle_core::Result<Tensor> {
            t.reshape((b, n, self.heads, self.head_dim))?
                .transpose(1, 2)?
                .contiguous()
        };
        let scale = 1.0 / (self.head_dim as f64).sqrt();
        let q = split((self.q.forward(x)? * scale)?)?;
        let k = split(self.k.forward(x)?)?;
        let v = split(self.v.forward(x)?)?;
        let mut att = q.matmul(&k.t()?)?;
        if let Some(m) = causal_mask {
            att = att.broadcast_add(m)?;
        }
        let att = candle_nn::ops::softmax_last_dim(&att)?;
        let y = att.matmul(&v)?.transpose(1, 2)?.reshape((b, n, h))?;
        self.out.forward(&y)
    }
}

#[derive(Debug, Clone)]
struct Mlp {
    fc1: FastLinear,
    fc2: FastLinear,
    act: Activation,
}

impl Mlp {
    fn new(
        vb: VarBuilder,
        c: &ClipTowerConfig,
        act: Activation,
        layout: WeightLayout,
    ) -> candle_core::Result<Self> {
        let (h, i) = (c.hidden_size, c.intermediate_size);
        Ok(Mlp {
            fc1: FastLinear::new(vb.pp("fc1"), h, i, true, layout)?,
            fc2: FastLinear::new(vb.pp("fc2"), i, h, true, layout)?,
            act,
        })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.fc1.forward_act(x, Some(self.act))?;
        self.fc2.forward(&h)
    }
}

#[derive(Debug, Clone)]
struct EncoderLayer {
    ln1: LayerNorm,
    attn: Attention,
    ln2: LayerNorm,
    mlp: Mlp,
}

impl EncoderLayer {
    /// `layout`: the image tower's in-major weights for the GEMM path, the text tower's panels for its few tokens.
    fn new(
        vb: VarBuilder,
        c: &ClipTowerConfig,
        cfg: &ClipConfig,
        layout: WeightLayout,
    ) -> candle_core::Result<Self> {
        let h = c.hidden_size;
        Ok(EncoderLayer {
            ln1: layer_norm(h, cfg.layer_norm_eps, vb.pp("layer_norm1"))?,
            attn: Attention::new(vb.pp("self_attn"), c, layout)?,
            ln2: layer_norm(h, cfg.layer_norm_eps, vb.pp("layer_norm2"))?,
            mlp: Mlp::new(vb.pp("mlp"), c, cfg.activation, layout)?,
        })
    }

    fn forward(&self, x: &Tensor, mask: Option<&Tensor>) -> candle_core::Result<Tensor> {
        let x = (x + self.attn.forward(&self.ln1.forward(x)?, mask)?)?;
        &x + self.mlp.forward(&self.ln2.forward(&x)?)?
    }
}

/// The ViT image tower.
#[derive(Debug, Clone)]
struct VisionTower {
    /// The patch embedding `[3·patch², width]` (in-major: row `c·patch² + y·patch + x`, as the GEMM reads it).
    patch_weight: Vec<f32>,
    class_embedding: Tensor,
    /// `[grid², width]` patch position embeddings and `[width]` the class one.
    patch_positions: Tensor,
    class_position: Tensor,
    pre_ln: LayerNorm,
    layers: Vec<vision::VisionBlock>,
    post_ln: LayerNorm,
    patch: usize,
    grid: usize,
    width: usize,
}

impl VisionTower {
    fn new(vb: VarBuilder, cfg: &ClipConfig) -> candle_core::Result<Self> {
        let c = &cfg.vision;
        let w = c.hidden_size;
        let grid = cfg.grid_size();
        let emb = vb.pp("embeddings");
        let pos = emb.get((grid * grid + 1, w), "position_embedding.weight")?;
        Ok(VisionTower {
            patch_weight: emb
                .get(
                    (w, 3, cfg.patch_size, cfg.patch_size),
                    "patch_embedding.weight",
                )?
                .flatten_from(1)?
                .t()?
                .contiguous()?
                .flatten_all()?
                .to_vec1::<f32>()?,
            class_embedding: emb.get(w, "class_embedding")?,
            class_position: pos.get(0)?,
            patch_positions: pos.narrow(0, 1, grid * grid)?,
            pre_ln: layer_norm(w, cfg.layer_norm_eps, vb.pp("pre_layrnorm"))?,
            layers: (0..c.num_hidden_layers)
                .map(|i| vision::VisionBlock::new(vb.pp(format!("encoder.layers.{i}")), c, cfg))
                .collect::<candle_core::Result<_>>()?,
            post_ln: layer_norm(w, cfg.layer_norm_eps, vb.pp("post_layernorm"))?,
            patch: cfg.patch_size,
            grid,
            width: w,
        })
    }

    /// The transformer blocks on token embeddings `[B, T, width]`, the last one as `last` says (with
    /// [`vision::LastBlock::ClassToken`] only each image's first token of the result is the blocks' output).
    fn blocks(&self, x: &Tensor, last: vision::LastBlock) -> candle_core::Result<Tensor> {
        let (b, t, w) = x.dims3()?;
        let mut rows = x.flatten_all()?.to_vec1::<f32>()?;
        vision::run_blocks(&self.layers, &mut rows, b, t, last);
        Tensor::from_vec(rows, (b, t, w), x.device())
    }

    /// Token embeddings `[B, 1 + gh·gw, width]` after `pre_layrnorm`, for pixel values `[B, 3, H, W]`.
    fn embed(&self, pixels: &Tensor) -> candle_core::Result<(Tensor, usize, usize)> {
        let (b, channels, h, w) = pixels.dims4()?;
        if channels != 3 {
            candle_core::bail!(
                "CLIP image tower expects [B, 3, H, W] pixels, got {channels} channels"
            );
        }
        let (p, width) = (self.patch, self.width);
        let (gh, gw) = (h / p, w / p);
        // The stride-`patch` convolution as one GEMM: each patch's 3·patch² pixels as a row (channel, row,
        // column: the weight's order), against the in-major weight.
        let px = pixels.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        let depth = 3 * p * p;
        // Every value of both buffers is written below, so recycled ones serve (`kernels::buffers`).
        let mut rows = crate::kernels::buffers::take(b * gh * gw * depth);
        for (i, row) in rows.chunks_exact_mut(depth).enumerate() {
            let (img, cell) = (i / (gh * gw), i % (gh * gw));
            let (py, pxl) = (cell / gw * p, cell % gw * p);
            for (c, chan) in row.chunks_exact_mut(p * p).enumerate() {
                let plane = &px[(img * 3 + c) * h * w..(img * 3 + c + 1) * h * w];
                for (y, run) in chan.chunks_exact_mut(p).enumerate() {
                    let at = (py + y) * w + pxl;
                    run.copy_from_slice(&plane[at..at + p]);
                }
            }
        }
        let mut embedded = crate::kernels::buffers::take(b * gh * gw * width);
        crate::kernels::sgemm_rows(
            b * gh * gw,
            width,
            depth,
            &rows,
            &self.patch_weight,
            width,
            1,
            &mut embedded,
            false,
            rayon::current_num_threads(),
        );
        crate::kernels::buffers::recycle(rows);
        let patches = Tensor::from_vec(embedded, (b, gh * gw, width), pixels.device())?;
        let pos = if (gh, gw) == (self.grid, self.grid) {
            self.patch_positions.clone()
        } else {
            let data = self
                .patch_positions
                .t()?
                .contiguous()?
                .flatten_all()?
                .to_vec1::<f32>()?;
            let resized = crate::core::image::resize_bicubic_torch(
                &data, self.width, self.grid, self.grid, gh, gw,
            );
            Tensor::from_vec(resized, (self.width, gh * gw), pixels.device())?.t()?
        };
        let patches = patches.broadcast_add(&pos)?;
        let cls = (&self.class_embedding + &self.class_position)?
            .reshape((1, 1, self.width))?
            .broadcast_as((b, 1, self.width))?;
        let x = Tensor::cat(&[&cls, &patches], 1)?;
        Ok((self.pre_ln.forward(&x)?, gh, gw))
    }
}

/// The causal text tower.
#[derive(Debug, Clone)]
struct TextTower {
    token_embedding: candle_nn::Embedding,
    position_embedding: Tensor,
    layers: Vec<EncoderLayer>,
    final_ln: LayerNorm,
}

impl TextTower {
    fn new(vb: VarBuilder, cfg: &ClipConfig) -> candle_core::Result<Self> {
        let c = &cfg.text;
        let emb = vb.pp("embeddings");
        Ok(TextTower {
            token_embedding: candle_nn::embedding(
                cfg.vocab_size,
                c.hidden_size,
                emb.pp("token_embedding"),
            )?,
            position_embedding: emb.get(
                (cfg.max_position_embeddings, c.hidden_size),
                "position_embedding.weight",
            )?,
            layers: (0..c.num_hidden_layers)
                .map(|i| {
                    EncoderLayer::new(
                        vb.pp(format!("encoder.layers.{i}")),
                        c,
                        cfg,
                        WeightLayout::Panels,
                    )
                })
                .collect::<candle_core::Result<_>>()?,
            final_ln: layer_norm(c.hidden_size, cfg.layer_norm_eps, vb.pp("final_layer_norm"))?,
        })
    }
}

/// A loaded CLIP model.
#[derive(Debug, Clone)]
pub struct ClipModel {
    pub config: ClipConfig,
    vision: VisionTower,
    text: TextTower,
    visual_projection: FastLinear,
    text_projection: FastLinear,
    /// The trained logit scale, `exp(logit_scale)`.
    pub logit_scale: f32,
    device: Device,
}

/// End-of-text token id of the CLIP vocabulary.
pub const CLIP_EOT: u32 = 49407;
/// Start-of-text token id.
pub const CLIP_SOT: u32 = 49406;

impl ClipModel {
    /// Builds the model from a VarBuilder over Hugging Face `CLIPModel` tensors.
    pub fn new(vb: VarBuilder, config: &ClipConfig) -> candle_core::Result<Self> {
        let p = config.projection_dim;
        let logit_scale = vb
            .get((), "logit_scale")?
            .to_dtype(DType::F32)?
            .to_scalar::<f32>()?
            .exp();
        Ok(ClipModel {
            vision: VisionTower::new(vb.pp("vision_model"), config)?,
            text: TextTower::new(vb.pp("text_model"), config)?,
            visual_projection: FastLinear::new(
                vb.pp("visual_projection"),
                config.vision.hidden_size,
                p,
                false,
                WeightLayout::InMajor,
            )?,
            text_projection: FastLinear::new(
                vb.pp("text_projection"),
                config.text.hidden_size,
                p,
                false,
                WeightLayout::Panels,
            )?,
            logit_scale,
            config: config.clone(),
            device: vb.device().clone(),
        })
    }

    /// Loads `model.safetensors` (f32 or f16 on disk; computed in f32), memory-mapped.
    pub fn load(weights: &Path, config: &ClipConfig) -> Result<Self> {
        if !weights.is_file() {
            return Err(Error::Weights {
                path: weights.into(),
                msg: "file not found".into(),
            });
        }
        let vb = crate::models::weights::mmap_var_builder(weights)?;
        Self::new(vb, config).map_err(|e| Error::Weights {
            path: weights.into(),
            msg: format!("not a CLIP model of this configuration: {e}"),
        })
    }

    /// Projected (not normalised) image embeddings `[B, projection_dim]` of pixel values `[B, 3, H, W]`.
    pub fn embed_pixels(&self, pixels: &Tensor) -> candle_core::Result<Tensor> {
        let (x, _, _) = self.vision.embed(pixels)?;
        let x = self.vision.blocks(&x, vision::LastBlock::ClassToken)?;
        let cls = self
            .vision
            .post_ln
            .forward(&x.narrow(1, 0, 1)?.squeeze(1)?)?;
        self.visual_projection.forward(&cls)
    }

    /// MaskCLIP dense features `[B, gh, gw, projection_dim]` (projected, not normalised) of pixel values
    /// `[B, 3, H, W]` with H, W multiples of the patch size.
    pub fn dense_image_features(&self, pixels: &Tensor) -> candle_core::Result<Tensor> {
        let (x, gh, gw) = self.vision.embed(pixels)?;
        if self.vision.layers.is_empty() {
            candle_core::bail!("MaskCLIP needs at least one vision block");
        }
        let v = self.vision.blocks(&x, vision::LastBlock::ValuePath)?;
        let v = self.vision.post_ln.forward(&v)?;
        let patches = v.narrow(1, 1, gh * gw)?;
        let feats = self.visual_projection.forward(&patches)?;
        let b = pixels.dim(0)?;
        feats.reshape((b, gh, gw, self.config.projection_dim))
    }

    /// Projected (not normalised) text embeddings `[B, projection_dim]` of token ids (each row: start token,
    /// text, end token, then anything). Only positions up to the batch's last end token are computed.
    pub fn embed_token_ids(&self, ids: &[Vec<u32>]) -> Result<Tensor> {
        if ids.is_empty() {
            return Err(Error::Input("no texts to embed".into()));
        }
        let ctx = self.config.max_position_embeddings;
        let eot: Vec<usize> = ids
            .iter()
            .enumerate()
            .map(|(i, row)| {
                // Hugging Face pools at argmax(ids): the first occurrence of the largest id (the end token).
                let max = *row.iter().max().unwrap_or(&0);
                row.iter()
                    .position(|&t| t == max)
                    .filter(|_| !row.is_empty())
                    .ok_or_else(|| Error::Input(format!("text {i} has no tokens")))
            })
            .collect::<Result<_>>()?;
        let len = eot.iter().max().copied().unwrap_or(0) + 1;
        if len > ctx {
            return Err(Error::Input(format!(
                "token sequence of {len} exceeds the context of {ctx}"
            )));
        }
        let b = ids.len();
        let mut flat = Vec::with_capacity(b * len);
        for row in ids {
            flat.extend((0..len).map(|j| row.get(j).copied().unwrap_or(0)));
        }
        let t = Tensor::from_vec(flat, (b, len), &self.device)?;
        let mut x = self.text.token_embedding.forward(&t)?;
        x = x.broadcast_add(&self.text.position_embedding.narrow(0, 0, len)?)?;
        let mask: Vec<f32> = (0..len)
            .flat_map(|i| (0..len).map(move |j| if j > i { f32::NEG_INFINITY } else { 0.0 }))
            .collect();
        let mask = Tensor::from_vec(mask, (1, 1, len, len), &self.device)?;
        for layer in &self.text.layers {
            x = layer.forward(&x, Some(&mask))?;
        }
        let x = self.text.final_ln.forward(&x)?;
        let idx = Tensor::from_vec(
            eot.iter().map(|&e| e as u32).collect::<Vec<_>>(),
            b,
            &self.device,
        )?;
        let pooled = x
            .gather(
                &idx.reshape((b, 1, 1))?
                    .broadcast_as((b, 1, x.dim(2)?))?
                    .contiguous()?,
                1,
            )?
            .squeeze(1)?;
        Ok(self.text_projection.forward(&pooled)?)
    }
}

/// L2-normalises the rows of `[N, D]`.
pub fn normalize_rows(x: &Tensor) -> candle_core::Result<Tensor> {
    x.broadcast_div(&x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?.maximum(1e-12)?)
}
