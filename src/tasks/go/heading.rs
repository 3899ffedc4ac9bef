//! The orientation search at a path's end: headings coarse to fine, or a full turn.

use serde::Serialize;

#[allow(unused_imports)]
use super::*;
use crate::{Error, Result};

/// Camera pitches tried at the best heading with [`GoConfig::search_pitch`], degrees (negative: looking down).
/// Low furniture (beds, toilets, tables) lies below the horizon of a level camera at 1.25 m, seen from the
/// 0.5–1 m standoff.
pub(crate) const FINAL_PITCHES_DEG: [f64; 3] = [0.0, -20.0, -40.0];

/// Default width of the heading window, degrees, centred on the bearing of the object found near the goal
/// ([`crate::planning::ObjectEstimate`]) from the path's end: 0, face it (renders only make the final view).
/// Measured with `lernr eval --previews` on validation apartments 8000–8001 when the robot still faced the goal
/// cell: facing it saw the target in 3 of 8 previews, a render search over a 60° window in 1 of 8 (and over
/// 120° in 1 of 7 on 7000–7001) — the household model on the blurry RNR renders cannot steer the heading, the
/// map (codes fused from real frames, obstacle cells) can. 360 gives the paper's full-turn search.
pub const DEFAULT_HEADING_WINDOW_DEG: f64 = 0.0;

pub use crate::core::geometry::pose::look_pose;

/// Result of a heading search.
#[derive(Debug, Clone, Serialize)]
pub struct HeadingSearch {
    /// Best heading, lernr's yaw in radians, in (-π, π].
    pub yaw_rad: f64,
    /// Camera pitch of the final view, radians (0 level, negative looking down): down at the object's aim
    /// height (`crate::planning::ObjectEstimate::pitch_from`), or with [`GoConfig::search_pitch`] the best of that
    /// and `FINAL_PITCHES_DEG` at the best heading.
    pub pitch_rad: f64,
    /// Renders spent on the pitch (after the headings in `tried`).
    pub pitches_tried: usize,
    pub score: f32,
    /// Every heading tried, in order, with its score.
    pub tried: Vec<(f64, f32)>,
}

pub(super) fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI + 1e-12 {
        std::f64::consts::PI
    } else {
        w
    }
}

/// Scores `coarse` evenly spaced headings, then refines `levels` times around the best: each level tries
/// the best ± half the previous spacing (12 coarse + 2 per level: 12 + 2·4 = 20 renders for 1.9° spacing,
/// against 360 for a per-degree sweep).
pub fn coarse_to_fine(
    score: impl FnMut(f64) -> Result<f32>,
    coarse: usize,
    levels: usize,
) -> Result<HeadingSearch> {
    coarse_to_fine_within(score, 0.0, std::f64::consts::TAU, coarse, levels)
}

/// [`coarse_to_fine`] over the window of `width_rad` centred on `centre_rad` (a full turn when `width_rad`
/// ≥ 2π): `coarse` headings at the centres of equal parts of the window, then `levels` refinements.
pub(crate) fn coarse_to_fine_within(
    mut score: impl FnMut(f64) -> Result<f32>,
    centre_rad: f64,
    width_rad: f64,
    coarse: usize,
    levels: usize,
) -> Result<HeadingSearch> {
    if coarse == 0 {
        return Err(Error::Config(
            "at least one coarse heading is needed".into(),
        ));
    }
    if !(width_rad.is_finite() && width_rad > 0.0) {
        return Err(Error::Config(format!(
            "the heading window must be a positive angle, got {width_rad} rad"
        )));
    }
    let full = width_rad >= std::f64::consts::TAU - 1e-9;
    let step0 = width_rad.min(std::f64::consts::TAU) / coarse as f64;
    let first = if full {
        0.0
    } else {
        centre_rad - width_rad / 2.0 + step0 / 2.0
    };
    let mut tried = Vec::new();
    for k in 0..coarse {
        let yaw = wrap(first + k as f64 * step0);
        tried.push((yaw, score(yaw)?));
    }
    let mut best = best_of(&tried);
    let mut step = step0 / 2.0;
    for _ in 0..levels {
        let centre = best.0;
        for yaw in [wrap(centre - step), wrap(centre + step)] {
            let s = score(yaw)?;
            tried.push((yaw, s));
            if s > best.1 {
                best = (yaw, s);
            }
        }
        step /= 2.0;
    }
    Ok(HeadingSearch {
        yaw_rad: best.0,
        pitch_rad: 0.0,
        pitches_tried: 0,
        score: best.1,
        tried,
    })
}

/// Every one of `n` evenly spaced headings (the paper's per-degree search with n = 360).
pub fn full_sweep(mut score: impl FnMut(f64) -> Result<f32>, n: usize) -> Result<HeadingSearch> {
    let tried = (0..n.max(1))
        .map(|k| {
            let yaw = wrap(k as f64 * std::f64::consts::TAU / n.max(1) as f64);
            Ok((yaw, score(yaw)?))
        })
        .collect::<Result<Vec<_>>>()?;
    let best = best_of(&tried);
    Ok(HeadingSearch {
        yaw_rad: best.0,
        pitch_rad: 0.0,
        pitches_tried: 0,
        score: best.1,
        tried,
    })
}

pub(super) fn best_of(tried: &[(f64, f32)]) -> (f64, f32) {
    tried.iter().copied().fold(
        (0.0, f32::NEG_INFINITY),
        |b, t| if t.1 > b.1 { t } else { b },
    )
}
