//! Training (cargo feature `train`): the household vision-language image tower, with candle's autograd.
//!
//! Why candle and not burn: one training step of the tower (forward, patch cross-entropy, backward, AdamW, batch
//! 16, 2 threads) takes 0.52 s with candle's autograd and 11.0 s with burn 0.22's ndarray backend
//! (`examples/household_train_step.rs`; the burn side measured with the same network), far past the 1.5× that
//! justifies leaving burn.

pub mod household;
pub mod locator;

use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::models::efficientnet_lite::EfficientNetLite;
use crate::models::household::{HouseholdImageTower, HouseholdVlConfig};
use crate::sim::classes::Split;
use crate::sim::sources::FurnitureSources;
use household::{train_scene_seed, DataConfig, TrainConfig};

/// File name of a training recipe, written beside the weights it produced (with `config.json`).
pub(crate) const RECIPE_FILE: &str = "recipe.json";

/// Everything that decides what `lernr train-vl` trains: the data (apartments, views, augmentations), the
/// tower (scratch CNN or heads on a backbone) and the optimisation. `Default` is `lernr train-vl`'s defaults (the
/// command line takes its defaults from here); training writes the recipe it used beside the weights
/// (`RECIPE_FILE`), so that a model card's recipe is a file: `models/household-vl/recipe.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainRecipe {
    /// Seed of the initialisation, the batches and the augmentations.
    pub seed: u64,
    /// Training apartments (layout seeds [`household::train_scene_seed`]).
    pub scenes: usize,
    /// Walk length per training apartment; every third frame is used.
    pub frames: usize,
    /// Object-centred views per object and training apartment.
    pub views: usize,
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: f64,
    /// AdamW's decoupled weight decay.
    pub weight_decay: f64,
    /// Probability that an object crop's background is replaced by a random training frame.
    pub background_swap: f64,
    /// Also train the dense head on the object crops.
    pub crop_patches: bool,
    /// Probability that a piece of furniture is shown in other colours.
    pub recolour_prob: f64,
    /// Largest per-axis scale factor of the training furniture against its catalogue size (1: catalogue sizes).
    pub furniture_stretch: f64,
    /// Share of each class's training models the apartments draw from, in (0, 1].
    pub model_share: f64,
    /// New training apartments for every epoch after the first.
    pub fresh_scenes: bool,
    /// The pretrained backbone the heads read (`efficientnet-lite0`, `-lite1`, `-lite2`), or none (the
    /// from-scratch CNN).
    pub backbone: Option<String>,
    /// With a backbone: hidden width of the heads' MLP (0: linear heads).
    pub head_hidden: usize,
    /// With a backbone: fine-tune its blocks from this one on.
    pub tune_from: Option<usize>,
    /// Learning rate of the fine-tuned backbone blocks.
    pub backbone_learning_rate: f64,
    /// Training-only furniture added to Sweet Home 3D's training models (other libraries, procedural pieces);
    /// empty (and absent from `recipe.json`): Sweet Home 3D's alone, as every recipe before.
    #[serde(default, skip_serializing_if = "FurnitureSources::is_empty")]
    pub furniture: FurnitureSources,
}

impl Default for TrainRecipe {
    fn default() -> Self {
        TrainRecipe {
            seed: 0,
            scenes: 12,
            frames: 300,
            views: 3,
            epochs: 4,
            batch: 16,
            learning_rate: 2e-3,
            weight_decay: 0.05,
            background_swap: 0.0,
            crop_patches: false,
            recolour_prob: 0.0,
            furniture_stretch: 1.0,
            model_share: 1.0,
            fresh_scenes: false,
            backbone: None,
            head_hidden: 512,
            tune_from: None,
            backbone_learning_rate: 1e-4,
            furniture: FurnitureSources::default(),
        }
    }
}

impl TrainRecipe {
    /// Writes the recipe as `dir/recipe.json`.
    pub fn write(&self, dir: &Path) -> crate::Result<std::path::PathBuf> {
        let path = dir.join(RECIPE_FILE);
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| crate::Error::Serialization(format!("the training recipe: {e}")))?;
        crate::core::fsutil::write_atomic(&path, (text + "\n").as_bytes())?;
        Ok(path)
    }

    /// Reads `path` (a `RECIPE_FILE`).
    pub fn read(path: &Path) -> crate::Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| crate::Error::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| {
            crate::Error::Config(format!("{}: not a training recipe: {e}", path.display()))
        })
    }
}

impl TrainRecipe {
    /// The training apartments of `epoch` (the first epoch's, or with [`TrainRecipe::fresh_scenes`] new ones for
    /// every epoch), with the recipe's augmentations.
    pub fn train_data(&self, epoch: usize) -> DataConfig {
        DataConfig {
            split: Split::Train,
            first_seed: train_scene_seed(epoch, 0),
            scenes: self.scenes,
            frames_per_scene: self.frames,
            frame_stride: 3,
            views_per_object: self.views,
            recolour_prob: self.recolour_prob,
            furniture_stretch: self.furniture_stretch,
            model_share: self.model_share,
        }
    }

    /// The optimisation settings.
    pub fn train_config(&self) -> TrainConfig {
        TrainConfig {
            seed: self.seed,
            epochs: self.epochs,
            batch: self.batch,
            learning_rate: self.learning_rate,
            weight_decay: self.weight_decay,
            backbone_learning_rate: self.backbone_learning_rate,
            background_swap: self.background_swap,
            crop_patches: self.crop_patches,
        }
    }

    /// The tower this recipe trains and the backbone it reads: with [`TrainRecipe::backbone`] and no
    /// `model_config`, the backbone beside `weights_dir` is loaded and hashed once (the hash goes into the
    /// config) and checked to be tunable from [`TrainRecipe::tune_from`]; otherwise `model_config`, or when
    /// evaluating an existing tower its `config.json` in `weights_dir` if there is one, or the shipped CNN's
    /// architecture — a config naming a backbone loads it through the checked path.
    pub fn tower_config(
        &self,
        model_config: Option<&Path>,
        evaluate_only: bool,
        weights_dir: &Path,
    ) -> crate::Result<(HouseholdVlConfig, Option<Arc<EfficientNetLite>>)> {
        if let (None, Some(name)) = (model_config, &self.backbone) {
            let dir = crate::models::household::backbone_dir(weights_dir, name);
            let net = EfficientNetLite::load_named(&dir, name)?;
            let sha = crate::core::fsutil::sha256_file(&net.weights)?;
            let mut model =
                HouseholdVlConfig::efficientnet_lite(name, self.head_hidden, Some(sha))?;
            if let (Some(b), Some(from)) = (model.backbone.as_mut(), self.tune_from) {
                EfficientNetLite::check_tunable(&net.config, from)?;
                b.tuned_from_block = Some(from);
            }
            return Ok((model, Some(Arc::new(net))));
        }
        let config_path = weights_dir.join("config.json");
        let model = match model_config {
            Some(path) => HouseholdVlConfig::from_json_file(path)?,
            None if evaluate_only && config_path.is_file() => {
                HouseholdVlConfig::from_json_file(&config_path)?
            }
            None => HouseholdVlConfig::default(),
        };
        let net = match &model.backbone {
            Some(b) => Some(Arc::new(crate::models::household::load_backbone(
                weights_dir,
                b,
            )?)),
            None => None,
        };
        Ok((model, net))
    }
}

/// Evaluation data: walk frames (every third) and `views` object-centred views per object of `scenes`
/// apartments from `first_seed` on, without augmentations.
pub fn eval_data(
    split: Split,
    first_seed: u64,
    scenes: usize,
    frames: usize,
    views: usize,
) -> DataConfig {
    DataConfig {
        split,
        first_seed,
        scenes,
        frames_per_scene: frames,
        frame_stride: 3,
        views_per_object: views,
        recolour_prob: 0.0,
        furniture_stretch: 1.0,
        model_share: 1.0,
    }
}

/// A trained tower read back from `weights` for `model` (with its fine-tuned backbone top swapped into `backbone`
/// when the config says it was tuned).
pub fn load_tower(
    weights: &Path,
    model: &HouseholdVlConfig,
    backbone: Option<&Arc<EfficientNetLite>>,
) -> crate::Result<HouseholdImageTower> {
    let vb = crate::models::weights::mmap_var_builder(weights)?;
    let mut tower =
        HouseholdImageTower::new(vb.clone(), model).map_err(|e| crate::Error::Weights {
            path: weights.into(),
            msg: format!("not an image tower of the configured architecture: {e}"),
        })?;
    if let (Some(net), Some(b)) = (backbone, &model.backbone) {
        let mut net = (**net).clone();
        crate::models::household::apply_tuned_top(&mut net, b, &vb, weights)?;
        tower = tower.with_backbone(Arc::new(net));
    }
    Ok(tower)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recipe_file_reads_back_as_written() {
        let dir = std::env::temp_dir().join(format!("lernr-recipe-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let recipe = TrainRecipe {
            scenes: 40,
            epochs: 2,
            backbone: Some("efficientnet-lite0".into()),
            tune_from: Some(14),
            ..TrainRecipe::default()
        };
        let path = recipe.write(&dir).unwrap();
        assert_eq!(path, dir.join(RECIPE_FILE));
        assert_eq!(TrainRecipe::read(&path).unwrap(), recipe);
        std::fs::write(&path, "{\"seed\": 1}").unwrap();
        assert!(matches!(
            TrainRecipe::read(&path),
            Err(crate::Error::Config(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
