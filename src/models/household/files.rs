//! Reading a tower's config and backbone from its folder, and the prompt a query is embedded as.

use std::path::{Path, PathBuf};

use candle_nn::VarBuilder;

#[allow(unused_imports)]
use super::*;
use crate::core::error::{Error, Result};
use crate::models::efficientnet_lite::{EfficientNetLite, EfficientNetLiteConfig};

impl HouseholdVlConfig {
    /// SHA-256 (hex) of the config as canonical JSON (serde's field order, no whitespace): two configs that
    /// load the same weights into different networks (e.g. another global pooling) differ here.
    pub fn sha256(&self) -> Result<String> {
        use sha2::Digest;
        let json = serde_json::to_vec(self)
            .map_err(|e| Error::Serialization(format!("household VL config: {e}")))?;
        Ok(format!("{:x}", sha2::Sha256::digest(&json)))
    }

    /// Reads a config JSON file.
    pub fn from_json_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let config: Self = serde_json::from_str(&text).map_err(|e| Error::Weights {
            path: path.into(),
            msg: format!("not a household VL config: {e}"),
        })?;
        config.validate().map_err(|e| Error::Weights {
            path: path.into(),
            msg: e.to_string(),
        })?;
        Ok(config)
    }

    /// Checks what [`HouseholdImageTower::new`] needs of the config (a known backbone, or as many strides as
    /// channel widths), so that a bad config file reads as one and not as a failed tensor operation.
    pub(crate) fn validate(&self) -> Result<()> {
        match &self.backbone {
            Some(b) => EfficientNetLiteConfig::named(&b.name).map(|_| ()),
            None if self.channels.len() != self.strides.len() || self.channels.is_empty() => {
                Err(Error::Config(format!(
                    "household VL config: channels ({}) and strides ({}) must have the same, non-zero length",
                    self.channels.len(),
                    self.strides.len()
                )))
            }
            None => Ok(()),
        }
    }
}

/// The prompt a query text is embedded as: short bare noun phrases get the article the training labels had
/// ("couch" → "a couch"); sentences and phrases with an article are kept as written.
pub fn query_prompt(text: &str) -> String {
    let t = text.trim();
    let first = t.split_whitespace().next().unwrap_or("").to_lowercase();
    let words = t.split_whitespace().count();
    if words > 3 || ["a", "an", "the"].contains(&first.as_str()) || t.ends_with('?') {
        t.to_string()
    } else if t.starts_with(['a', 'e', 'i', 'o', 'u', 'A', 'E', 'I', 'O', 'U']) {
        format!("an {t}")
    } else {
        format!("a {t}")
    }
}

/// Where a backbone tower in `household_dir` finds its backbone `name` (`"efficientnet-lite0"`, …):
/// `$LERNR_EFFICIENTNET`, else the folder of that name beside `household_dir` (`models/efficientnet-lite0`,
/// where `scripts/fetch-efficientnet.sh [--variant …]` puts it).
pub fn backbone_dir(household_dir: &Path, name: &str) -> PathBuf {
    match std::env::var_os("LERNR_EFFICIENTNET") {
        Some(dir) => PathBuf::from(dir),
        None => household_dir
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(name),
    }
}

/// Loads the backbone a config names and checks it is the file the heads were trained on.
pub fn load_backbone(household_dir: &Path, backbone: &BackboneConfig) -> Result<EfficientNetLite> {
    let dir = backbone_dir(household_dir, &backbone.name);
    let net = EfficientNetLite::load_named(&dir, &backbone.name)?;
    if let Some(want) = &backbone.sha256 {
        let got = crate::core::fsutil::sha256_file(&net.weights)?;
        if &got != want {
            return Err(Error::Weights {
                path: net.weights.clone(),
                msg: format!(
                    "sha256 {got}, but the household model's heads were trained on {want}: fetch the \
                     backbone with scripts/fetch-efficientnet.sh --variant {}",
                    backbone.name.trim_start_matches("efficientnet-")
                ),
            });
        }
    }
    Ok(net)
}

/// Swaps the fine-tuned top stored with the heads (`heads`, read from `heads_file`) into the pretrained
/// backbone, if the config says it was fine-tuned ([`BackboneConfig::tuned_from_block`]).
pub fn apply_tuned_top(
    net: &mut EfficientNetLite,
    backbone: &BackboneConfig,
    heads: &VarBuilder,
    heads_file: &Path,
) -> Result<()> {
    if let Some(from) = backbone.tuned_from_block {
        net.replace_top(&heads.pp(TUNED_BACKBONE_PREFIX), from)
            .map_err(|e| Error::Weights {
                path: heads_file.into(),
                msg: format!("the fine-tuned backbone blocks {from}… do not load: {e}"),
            })?;
    }
    Ok(())
}
