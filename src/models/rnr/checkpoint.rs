//! Reading weights: PyTorch zip checkpoints (through candle's pickle reader) and safetensors, and
//! converting the former to the latter.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::RnrVariant;
use crate::core::error::{Error, Result};

/// Where a model's weights came from, recorded in map metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeightsInfo {
    /// The file the weights were read from, as given.
    pub path: PathBuf,
    /// SHA-256 of that file.
    pub sha256: String,
    /// SHA-256 of the tensors themselves (sorted names, shapes and f32 little-endian values): the same for a
    /// checkpoint and its `lernr convert`ed safetensors. Maps are matched to decoders by this.
    pub tensors_sha256: String,
    /// The RNR-Map variant, when known.
    pub variant: Option<RnrVariant>,
}

/// Loads every tensor of a weights file, by name. `.safetensors` files are read as such; anything else is
/// read as a PyTorch checkpoint, taking its `state_dict` entry when it has one (the large RNR-Map
/// checkpoint) or the top-level dict otherwise (the small one).
pub fn load_tensors(path: &Path) -> Result<(HashMap<String, Tensor>, WeightsInfo)> {
    if !path.is_file() {
        return Err(Error::Weights {
            path: path.into(),
            msg: "file not found (see the README for where the RNR-Map checkpoints come from)"
                .into(),
        });
    }
    let wrap = |msg: String| Error::Weights {
        path: path.into(),
        msg,
    };
    let tensors: HashMap<String, Tensor> = if path.extension().is_some_and(|e| e == "safetensors") {
        candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(|e| wrap(format!("cannot read safetensors: {e}")))?
    } else {
        // candle's pickle reader panics on some damaged pickles (found by fuzzing): an error here, as any other.
        let read = |key: Option<&str>| {
            crate::core::panic_guard::catch_foreign_panic(|| {
                candle_core::pickle::read_all_with_key(path, key)
            })
            .map_err(|panic| format!("malformed pickle (the pickle reader failed: {panic})"))
            .and_then(|r| r.map_err(|e| e.to_string()))
        };
        let list = match read(Some("state_dict")) {
            Ok(list) if !list.is_empty() => list,
            _ => read(None).map_err(|e| {
                wrap(format!(
                    "cannot read as a PyTorch checkpoint (truncated or not a zip checkpoint?): {e}"
                ))
            })?,
        };
        list.into_iter().collect()
    };
    if tensors.is_empty() {
        return Err(wrap("holds no tensors".into()));
    }
    let sha256 = crate::core::fsutil::sha256_file(path)?;
    let tensors_sha256 = tensors_fingerprint(&tensors).map_err(|e| wrap(e.to_string()))?;
    Ok((
        tensors,
        WeightsInfo {
            path: path.into(),
            sha256,
            tensors_sha256,
            variant: None,
        },
    ))
}

/// SHA-256 over the sorted tensor names, shapes and f32 values.
fn tensors_fingerprint(tensors: &HashMap<String, Tensor>) -> candle_core::Result<String> {
    use sha2::{Digest, Sha256};
    let mut names: Vec<&String> = tensors.keys().collect();
    names.sort();
    let mut h = Sha256::new();
    for name in names {
        let t = &tensors[name];
        h.update(name.as_bytes());
        for d in t.dims() {
            h.update((*d as u64).to_le_bytes());
        }
        for v in t
            .to_dtype(candle_core::DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?
        {
            h.update(v.to_le_bytes());
        }
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Converts a PyTorch checkpoint to safetensors (same tensor names, f32), atomically. Returns the number of
/// tensors written.
pub fn convert_to_safetensors(input: &Path, output: &Path) -> Result<usize> {
    let (tensors, _) = load_tensors(input)?;
    let mut names: Vec<_> = tensors.keys().cloned().collect();
    names.sort();
    let mut buffers = Vec::with_capacity(names.len());
    for name in &names {
        let t = tensors[name]
            .to_dtype(candle_core::DType::F32)?
            .contiguous()?;
        let bytes: Vec<u8> = t
            .flatten_all()?
            .to_vec1::<f32>()?
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        buffers.push((name.clone(), t.dims().to_vec(), bytes));
    }
    let views: Vec<(String, safetensors::tensor::TensorView)> = buffers
        .iter()
        .map(|(n, shape, bytes)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), bytes)
                .map(|v| (n.clone(), v))
                .map_err(|e| Error::Weights {
                    path: input.into(),
                    msg: e.to_string(),
                })
        })
        .collect::<Result<_>>()?;
    let mut meta = HashMap::new();
    meta.insert("converted_from".to_string(), input.display().to_string());
    let bytes = safetensors::serialize(views, Some(meta)).map_err(|e| Error::Weights {
        path: output.into(),
        msg: e.to_string(),
    })?;
    crate::core::fsutil::write_atomic(output, &bytes)?;
    Ok(names.len())
}
