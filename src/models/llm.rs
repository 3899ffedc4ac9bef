//! A local chat LLM from a GGUF file, run by candle-transformers' quantized models (greedy decoding), for
//! turning affordance requests into things to search. The tokenizer is rebuilt from the GGUF's own metadata.
//!
//! The loader is chosen by the GGUF's `general.architecture`: `llama` (SmolLM2, Llama, Mistral) or `qwen2`
//! (Qwen2 / Qwen2.5).

use std::path::{Path, PathBuf};

use candle_core::quantized::gguf_file;
use candle_core::quantized::tokenizer::TokenizerFromGguf;
use candle_core::{Device, Tensor};

use crate::core::error::{Error, Result};

/// GGUF files smaller than this are dequantized to f32 at load (see [`LocalLlm::load`]).
pub(crate) const SMALL_MODEL_BYTES: u64 = 300_000_000;
/// Where `scripts/fetch-llm.sh` puts SmolLM2-135M-Instruct.
pub const DEFAULT_LLM_PATH: &str = "models/llm/SmolLM2-135M-Instruct.Q4_1.gguf";

enum Weights {
    Llama(candle_transformers::models::quantized_llama::ModelWeights),
    Qwen2(candle_transformers::models::quantized_qwen2::ModelWeights),
}

impl Weights {
    fn forward(&mut self, x: &Tensor, pos: usize) -> candle_core::Result<Tensor> {
        match self {
            Weights::Llama(m) => m.forward(x, pos),
            Weights::Qwen2(m) => m.forward(x, pos),
        }
    }
}

/// A quantized chat model and its tokenizer.
pub struct LocalLlm {
    pub path: PathBuf,
    pub architecture: String,
    weights: Weights,
    tokenizer: tokenizers::Tokenizer,
    /// Tokens that end an answer (end of turn / end of text).
    stop_ids: Vec<u32>,
}

impl LocalLlm {
    /// Loads a GGUF chat model.
    pub fn load(path: &Path) -> Result<Self> {
        let weights_err = |msg: String| Error::Weights {
            path: path.into(),
            msg,
        };
        if !path.is_file() {
            return Err(weights_err(
                "file not found (run scripts/fetch-llm.sh, which puts SmolLM2-135M-Instruct in models/llm, or \
                 pass --llm-model FILE.gguf)"
                    .into(),
            ));
        }
        // Small models run with f32 weights: prompts then go through GEMM instead of per-row quantized dot
        // products (SmolLM2-135M: prompt 1.7 → 0.5 s, answer 2.1 → 0.7 s on 2 cores) for 4x the memory
        // (~0.5 GB). Bigger files stay quantized. `CANDLE_DEQUANTIZE_ALL` set by the user wins.
        let size = std::fs::metadata(path)
            .map_err(|e| Error::io(path, e))?
            .len();
        if size < SMALL_MODEL_BYTES && std::env::var_os("CANDLE_DEQUANTIZE_ALL").is_none() {
            // candle reads this once per thread when the first quantized matmul is built (below).
            std::env::set_var("CANDLE_DEQUANTIZE_ALL", "1");
        }
        let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        // candle's GGUF reader panics on some damaged headers (a zero `general.alignment` divides by zero; found by
        // fuzzing): an error here, as any other.
        use crate::core::panic_guard::catch_foreign_panic;
        let content = catch_foreign_panic(|| gguf_file::Content::read(&mut file))
            .map_err(|panic| weights_err(format!("not a GGUF file: malformed header ({panic})")))?
            .map_err(|e| weights_err(format!("not a GGUF file: {e}")))?;
        check_tensor_extents(&content, size).map_err(weights_err)?;
        let architecture = match content.metadata.get("general.architecture") {
            Some(gguf_file::Value::String(s)) => s.clone(),
            _ => {
                return Err(weights_err(
                    "no general.architecture in the GGUF metadata".into(),
                ))
            }
        };
        check_hyperparameters(&content, &architecture).map_err(weights_err)?;
        let tokenizer = tokenizers::Tokenizer::from_gguf(&content)
            .map_err(|e| weights_err(format!("cannot build the tokenizer from the GGUF: {e}")))?;
        let device = Device::Cpu;
        let weights = match architecture.as_str() {
            "llama" => Weights::Llama(
                candle_transformers::models::quantized_llama::ModelWeights::from_gguf(
                    content, &mut file, &device,
                )
                .map_err(|e| weights_err(format!("cannot load llama weights: {e}")))?,
            ),
            "qwen2" => Weights::Qwen2(
                candle_transformers::models::quantized_qwen2::ModelWeights::from_gguf(
                    content, &mut file, &device,
                )
                .map_err(|e| weights_err(format!("cannot load qwen2 weights: {e}")))?,
            ),
            other => {
                return Err(weights_err(format!(
                    "architecture '{other}' is not supported (llama or qwen2)"
                )))
            }
        };
        let stop_ids = ["<|im_end|>", "<|endoftext|>", "</s>", "<|eot_id|>"]
            .iter()
            .filter_map(|t| tokenizer.token_to_id(t))
            .collect();
        Ok(LocalLlm {
            path: path.into(),
            architecture,
            weights,
            tokenizer,
            stop_ids,
        })
    }

    /// Greedy completion of `prompt` (already in the model's chat format): at most `max_tokens` new tokens,
    /// stopping at an end token or, with `stop_at_newline`, at the first newline after some text.
    pub fn complete(
        &mut self,
        prompt: &str,
        max_tokens: usize,
        stop_at_newline: bool,
    ) -> Result<String> {
        let enc = self
            .tokenizer
            .encode(prompt, false)
            .map_err(|e| Error::Tokenizer(format!("cannot tokenize the prompt: {e}")))?;
        let tokens: Vec<u32> = enc.get_ids().to_vec();
        if tokens.is_empty() {
            return Err(Error::Input("the prompt is empty".into()));
        }
        let device = Device::Cpu;
        let mut pos = 0;
        let weights = &mut self.weights;
        let tokenizer = &self.tokenizer;
        let generated = generate(
            max_tokens,
            &self.stop_ids,
            stop_at_newline,
            |last| {
                // The prompt first, then the token kept last (the cache holds the rest).
                let input = match last {
                    None => tokens.clone(),
                    Some(t) => vec![t],
                };
                let x = Tensor::new(input.as_slice(), &device)?.unsqueeze(0)?;
                let logits = weights.forward(&x, pos)?.squeeze(0)?;
                let logits = if logits.rank() == 2 {
                    logits.get(logits.dim(0)? - 1)?
                } else {
                    logits
                };
                pos += input.len();
                Ok(logits.argmax(0)?.to_scalar::<u32>()?)
            },
            |ids| decode(tokenizer, ids),
        )?;
        self.decode(&generated)
    }

    fn decode(&self, ids: &[u32]) -> Result<String> {
        decode(&self.tokenizer, ids)
    }
}

/// The most of each size a GGUF model may claim: candle allocates its rotary tables and caches from them before
/// reading any weight (a rotary dimension of 262,148 in a 600-byte file took 15 s and 2 GB; found by fuzzing).
const MAX_EMBEDDING_LENGTH: u64 = 1 << 16;
const MAX_CONTEXT_LENGTH: u64 = 1 << 20;
const MAX_BLOCKS: u64 = 1 << 10;

/// Checks the model sizes the GGUF metadata claims (`ARCH.embedding_length`, `.context_length`, `.block_count`,
/// `.attention.head_count`, `.rope.dimension_count`) against the limits above and each other, before candle builds
/// anything from them.
fn check_hyperparameters(
    content: &gguf_file::Content,
    architecture: &str,
) -> std::result::Result<(), String> {
    let get = |key: &str| -> Option<u64> {
        match content.metadata.get(&format!("{architecture}.{key}"))? {
            gguf_file::Value::U8(v) => Some(*v as u64),
            gguf_file::Value::U16(v) => Some(*v as u64),
            gguf_file::Value::U32(v) => Some(*v as u64),
            gguf_file::Value::U64(v) => Some(*v),
            gguf_file::Value::I8(v) => Some((*v).max(0) as u64),
            gguf_file::Value::I16(v) => Some((*v).max(0) as u64),
            gguf_file::Value::I32(v) => Some((*v).max(0) as u64),
            gguf_file::Value::I64(v) => Some((*v).max(0) as u64),
            _ => None,
        }
    };
    let at_most = |key: &str, max: u64| match get(key) {
        Some(v) if v > max => Err(format!(
            "{architecture}.{key} is {v}, more than lernr loads ({max})"
        )),
        _ => Ok(()),
    };
    at_most("embedding_length", MAX_EMBEDDING_LENGTH)?;
    at_most("context_length", MAX_CONTEXT_LENGTH)?;
    at_most("block_count", MAX_BLOCKS)?;
    let embedding = get("embedding_length").unwrap_or(MAX_EMBEDDING_LENGTH);
    at_most("attention.head_count", embedding)?;
    at_most("attention.head_count_kv", embedding)?;
    at_most("rope.dimension_count", embedding)?;
    Ok(())
}

/// Checks that every tensor of a GGUF file lies inside it: a non-zero element count that does not overflow, a whole
/// number of its type's blocks, and its bytes between the data offset and the end of the file (`file_len`). candle
/// multiplies the dimensions unchecked when it reads a tensor (found by fuzzing), so this runs before any is read.
fn check_tensor_extents(
    content: &gguf_file::Content,
    file_len: u64,
) -> std::result::Result<(), String> {
    for (name, info) in &content.tensor_infos {
        let dims = info.shape.dims();
        let elems = dims
            .iter()
            .try_fold(1u64, |n, &d| n.checked_mul(d as u64))
            .ok_or_else(|| format!("tensor '{name}' has dimensions {dims:?}: too many elements"))?;
        if elems == 0 {
            // candle makes a typed slice of the empty buffer's dangling pointer (undefined behaviour; found by
            // fuzzing), and no model has an empty tensor.
            return Err(format!(
                "tensor '{name}' has dimensions {dims:?}: no elements"
            ));
        }
        let block = info.ggml_dtype.block_size() as u64;
        if !elems.is_multiple_of(block) {
            return Err(format!(
                "tensor '{name}' has {elems} elements, not a whole number of {:?} blocks of {block}",
                info.ggml_dtype
            ));
        }
        let bytes = (elems / block).checked_mul(info.ggml_dtype.type_size() as u64);
        let end = content
            .tensor_data_offset
            .checked_add(info.offset)
            .zip(bytes)
            .and_then(|(start, bytes)| start.checked_add(bytes));
        if end.is_none_or(|end| end > file_len) {
            return Err(format!(
                "tensor '{name}' ({dims:?}, {:?}) at offset {} does not fit in the file's {file_len} bytes \
                 (truncated or damaged?)",
                info.ggml_dtype, info.offset
            ));
        }
    }
    Ok(())
}

fn decode(tokenizer: &tokenizers::Tokenizer, ids: &[u32]) -> Result<String> {
    tokenizer
        .decode(ids, true)
        .map_err(|e| Error::Tokenizer(format!("cannot decode tokens: {e}")))
}

/// Greedy decoding's stopping rules, apart from the model: asks `next_token` (given the token kept last, None
/// for the first) for at most `max_tokens` tokens; a token of `stop_ids` ends the answer and is not kept; with
/// `stop_at_newline`, the answer ends after the token that brings a newline to the `decode`d text once some
/// text is there (that token is kept). Returns the kept tokens.
fn generate(
    max_tokens: usize,
    stop_ids: &[u32],
    stop_at_newline: bool,
    mut next_token: impl FnMut(Option<u32>) -> Result<u32>,
    decode: impl Fn(&[u32]) -> Result<String>,
) -> Result<Vec<u32>> {
    let mut generated: Vec<u32> = Vec::new();
    for _ in 0..max_tokens {
        let next = next_token(generated.last().copied())?;
        if stop_ids.contains(&next) {
            break;
        }
        generated.push(next);
        if stop_at_newline && decode(&generated)?.trim_start().contains('\n') {
            break;
        }
    }
    Ok(generated)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fake tokenizer: each id's text, concatenated.
    fn text_of(ids: &[u32]) -> Result<String> {
        Ok(ids
            .iter()
            .map(|&i| match i {
                1 => "\n",
                2 => "kitchen",
                3 => ",",
                4 => " oven",
                5 => "\n",
                6 => "bathroom",
                _ => "?",
            })
            .collect())
    }

    /// A fake model that answers `stream` in order and records what it was given each call.
    fn model<'a>(
        stream: &'a [u32],
        seen: &'a mut Vec<Option<u32>>,
    ) -> impl FnMut(Option<u32>) -> Result<u32> + 'a {
        move |last| {
            seen.push(last);
            Ok(stream[seen.len() - 1])
        }
    }

    /// An end token ends the answer without being kept, whichever of the stop ids it is, and the model is not
    /// asked again; each call gets the token kept last.
    #[test]
    fn generation_stops_before_an_end_token() {
        let mut seen = Vec::new();
        let out = generate(
            10,
            &[99, 98],
            false,
            model(&[2, 3, 98, 4], &mut seen),
            text_of,
        );
        assert_eq!(out.unwrap(), vec![2, 3]);
        assert_eq!(seen, vec![None, Some(2), Some(3)]);
        let mut seen = Vec::new();
        let out = generate(10, &[99, 98], true, model(&[99, 2], &mut seen), text_of);
        assert!(out.unwrap().is_empty());
        assert_eq!(seen.len(), 1);
    }

    /// With the newline stop, a leading newline does not stop, the first newline after text does (its token
    /// kept); without it the newline is ordinary text.
    #[test]
    fn generation_stops_after_the_first_newline_after_text() {
        let stream = [1, 2, 3, 4, 5, 6, 2, 2];
        let mut seen = Vec::new();
        let out = generate(8, &[99], true, model(&stream, &mut seen), text_of).unwrap();
        assert_eq!(out, vec![1, 2, 3, 4, 5]);
        assert_eq!(text_of(&out).unwrap(), "\nkitchen, oven\n");
        assert_eq!(seen.len(), 5);
        let mut seen = Vec::new();
        let out = generate(6, &[99], false, model(&stream, &mut seen), text_of).unwrap();
        assert_eq!(out, vec![1, 2, 3, 4, 5, 6]);
    }

    /// At most `max_tokens` tokens are asked for and kept; 0 asks the model nothing.
    #[test]
    fn generation_keeps_at_most_max_tokens() {
        let stream = [2; 10];
        let mut seen = Vec::new();
        let out = generate(3, &[99], true, model(&stream, &mut seen), text_of).unwrap();
        assert_eq!(out, vec![2, 2, 2]);
        assert_eq!(seen.len(), 3);
        let mut seen = Vec::new();
        let out = generate(0, &[99], false, model(&stream, &mut seen), text_of).unwrap();
        assert!(out.is_empty());
        assert!(seen.is_empty());
    }
}
