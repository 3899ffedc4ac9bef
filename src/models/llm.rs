//! A local chat LLM from a GGUF file, run by candle-transformers' quantized models (greedy decoding), for
//! turning affordance requests into things to search. The tokenizer is rebuilt from the GGUF's own metadata.
//!
//! The loader is chosen by the GGUF's `general.architecture`: `llama` (SmolLM2, Llama, Mistral) or `qwen2`
//! (Qwen2 / Qwen2.5).

use std::path::{Path, PathBuf};

use candle_core::quantized::gguf_file;
use candle_core::quantized::tokenizer::TokenizerFromGguf;
use candle_core::{Device, Tensor};

use crate::error::{Error, Result};

/// GGUF files smaller than this are dequantized to f32 at load (see [`LocalLlm::load`]).
pub const SMALL_MODEL_BYTES: u64 = 300_000_000;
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
        let content = gguf_file::Content::read(&mut file)
            .map_err(|e| weights_err(format!("not a GGUF file: {e}")))?;
        let architecture = match content.metadata.get("general.architecture") {
            Some(gguf_file::Value::String(s)) => s.clone(),
            _ => {
                return Err(weights_err(
                    "no general.architecture in the GGUF metadata".into(),
                ))
            }
        };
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
            .map_err(|e| Error::InvalidArgument(format!("cannot tokenize the prompt: {e}")))?;
        let mut tokens: Vec<u32> = enc.get_ids().to_vec();
        if tokens.is_empty() {
            return Err(Error::InvalidArgument("the prompt is empty".into()));
        }
        let device = Device::Cpu;
        let mut generated: Vec<u32> = Vec::new();
        let mut pos = 0;
        let mut input = tokens.clone();
        for _ in 0..max_tokens {
            let x = Tensor::new(input.as_slice(), &device)?.unsqueeze(0)?;
            let logits = self.weights.forward(&x, pos)?.squeeze(0)?;
            let logits = if logits.rank() == 2 {
                logits.get(logits.dim(0)? - 1)?
            } else {
                logits
            };
            pos += input.len();
            let next = logits.argmax(0)?.to_scalar::<u32>()?;
            if self.stop_ids.contains(&next) {
                break;
            }
            generated.push(next);
            tokens.push(next);
            input = vec![next];
            if stop_at_newline {
                let text = self.decode(&generated)?;
                if text.trim_start().contains('\n') {
                    break;
                }
            }
        }
        self.decode(&generated)
    }

    fn decode(&self, ids: &[u32]) -> Result<String> {
        self.tokenizer
            .decode(ids, true)
            .map_err(|e| Error::InvalidArgument(format!("cannot decode tokens: {e}")))
    }
}
