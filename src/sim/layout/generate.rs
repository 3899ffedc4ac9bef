//! A whole apartment from a seed: the options, and the plan furnished.

use serde::Serialize;

#[allow(unused_imports)]
use super::*;
use crate::core::rng::SimRng;
use crate::sim::classes::{Split, Vocabulary};

/// Variations of `generate` beyond the seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LayoutOptions {
    /// Largest per-axis scale factor of a piece of furniture against its catalogue size: each of width,
    /// height and depth is scaled by a factor drawn log-uniformly in `[1/s, s]` (its own random stream). 1:
    /// catalogue sizes (the default, and what evaluation scenes use); > 1 (up to [`MAX_FURNITURE_STRETCH`])
    /// gives training data models of other proportions than the catalogue's.
    pub furniture_stretch: f64,
    /// Share of each class's models of the split that scenes draw from, in (0, 1]: the first
    /// `max(1, ⌈share · n⌉)` of the class's `n` models in catalogue order (1: all of them, the default and what
    /// evaluation scenes use). An ablation of training data: how held-out accuracy grows with the number of
    /// distinct models per class.
    pub model_share: f64,
}

impl Default for LayoutOptions {
    fn default() -> Self {
        Self {
            furniture_stretch: 1.0,
            model_share: 1.0,
        }
    }
}

/// The number of a class's `n` models that scenes draw from with [`LayoutOptions::model_share`] `share`:
/// `max(1, ⌈share · n⌉)`, at most `n`.
pub fn models_kept(n: usize, share: f64) -> usize {
    if n == 0 {
        return 0;
    }
    ((share * n as f64).ceil() as usize).clamp(1, n)
}

/// The largest [`LayoutOptions::furniture_stretch`] accepted.
pub const MAX_FURNITURE_STRETCH: f64 = 2.0;

/// Stream of [`SimRng`] the furniture stretches are drawn from.
pub(super) const STRETCH_STREAM: u64 = 3;

/// Generates a furnished apartment for `seed` with models of `split`. Pieces that fit nowhere are left out;
/// the same inputs give the same layout. With default `options` every model keeps its catalogue size.
pub(crate) fn generate(
    seed: u64,
    split: Split,
    vocab: &Vocabulary,
    palette: &TexturePalette,
    options: &LayoutOptions,
) -> Layout {
    let mut rng = SimRng::new(seed, 1);
    let layout = floor_plan(seed, split, palette, &mut rng);
    let mut placer = Placer {
        vocab,
        split,
        layout,
        rng,
        stretch_rng: SimRng::new(seed, STRETCH_STREAM),
        options: *options,
    };
    for room in 0..placer.layout.rooms.len() {
        placer.furnish(room);
    }
    placer.layout
}
