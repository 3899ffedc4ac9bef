//! Language and image queries over a map's vision-language channels: per-cell scores, goals, candidates for
//! ambiguous queries, and multi-object search.
//!
//! Scores (cells never observed score 0):
//! * [`ScoreMode::Joint`] (Le-RNR-Map): `softmax(100 · [⟨m, t_q⟩, ⟨m, t_1⟩, …, ⟨m, t_K⟩])₀` over the query and the
//!   negative prompts, with the cell code `m` as stored (not re-normalised), as the official code;
//! * [`ScoreMode::Pairwise`] (LERF): `min_j softmax(10 · [cos(m, t_q), cos(m, t_j)])₀`;
//! * [`ScoreMode::Cosine`]: `cos(m, q)`, for picture queries. The negatives are text prompts, and CLIP-like
//!   models put image–image similarities far above image–text ones (the modality gap), so a picture saturates
//!   both softmax forms at 1 everywhere it resembles anything; pictures are therefore ranked by cosine.

use serde::Serialize;

use crate::core::error::{Error, Result};
use crate::core::geometry::pose::{pose_to_row_major, Pose};
use crate::map::{LatentMap, VlChannels};
use crate::vl::VisionLanguage;

pub mod affordance;
pub mod locate;

pub use crate::core::text::split_list;
pub use crate::vl::{ScoreMode, DEFAULT_NEGATIVES, JOINT_SCALE};

/// Inverse temperature of the pairwise softmax (LERF).
pub(crate) const PAIRWISE_SCALE: f32 = 10.0;
/// Le-RNR-Map's suppression radius around a found candidate: its 500 nearest cells ≈ 3.15 m.
pub const DEFAULT_SUPPRESS_RADIUS_M: f64 = 3.15;
/// Le-RNR-Map's stopping score for further candidates.
pub(crate) const DEFAULT_THRESHOLD: f32 = 0.6;

/// The stopping score for further candidates by default: Le-RNR-Map's [`DEFAULT_THRESHOLD`] for the softmax
/// scores (probabilities), none for cosine (not a probability: up to `max_candidates` are reported).
pub(crate) fn default_threshold(mode: ScoreMode) -> f32 {
    match mode {
        ScoreMode::Cosine => f32::NEG_INFINITY,
        _ => DEFAULT_THRESHOLD,
    }
}

/// Query settings.
#[derive(Debug, Clone)]
pub struct QueryConfig {
    pub negatives: Vec<String>,
    pub mode: ScoreMode,
    /// Cells within this distance of a candidate are suppressed before the next one, metres.
    pub suppress_radius_m: f64,
    /// Further candidates are reported while their score exceeds this.
    pub threshold: f32,
    /// At most this many candidates per query (the first is always reported).
    pub max_candidates: usize,
}

impl QueryConfig {
    /// The settings for queries with `vl`, the one place where "the model's own" is decided: `negatives` and
    /// `mode` as given, or where `None` the model's ([`VisionLanguage::default_negatives`],
    /// [`VisionLanguage::default_text_score`]); the stopping score that goes with the mode
    /// (`default_threshold`); Le-RNR-Map's suppression radius; one candidate.
    ///
    /// ```
    /// # use lernr::query::{QueryConfig, ScoreMode};
    /// # fn demo(vl: &dyn lernr::vl::VisionLanguage) {
    /// let cfg = QueryConfig { max_candidates: 3, ..QueryConfig::for_model(vl, None, Some(ScoreMode::Cosine)) };
    /// assert_eq!(cfg.threshold, f32::NEG_INFINITY); // cosines are not probabilities: no stopping score
    /// # }
    /// ```
    pub fn for_model(
        vl: &dyn VisionLanguage,
        negatives: Option<Vec<String>>,
        mode: Option<ScoreMode>,
    ) -> Self {
        let mode = mode.unwrap_or_else(|| vl.default_text_score());
        QueryConfig {
            negatives: negatives.unwrap_or_else(|| vl.default_negatives()),
            mode,
            suppress_radius_m: DEFAULT_SUPPRESS_RADIUS_M,
            threshold: default_threshold(mode),
            max_candidates: 1,
        }
    }
}

impl Default for QueryConfig {
    fn default() -> Self {
        QueryConfig {
            negatives: split_list(DEFAULT_NEGATIVES),
            mode: ScoreMode::Joint,
            suppress_radius_m: DEFAULT_SUPPRESS_RADIUS_M,
            threshold: DEFAULT_THRESHOLD,
            max_candidates: 10,
        }
    }
}

/// Joint score from similarities `[s_query, s_neg_1, …]` at inverse temperature `scale` (the model's logit
/// scale: [`JOINT_SCALE`] for CLIP).
pub(crate) fn joint_score(sims: &[f32], scale: f32) -> f32 {
    let max = sims
        .iter()
        .fold(f32::NEG_INFINITY, |m, &s| m.max(scale * s));
    let denom: f32 = sims.iter().map(|&s| (scale * s - max).exp()).sum();
    (scale * sims[0] - max).exp() / denom
}

/// Pairwise (LERF) score from cosines `[c_query, c_neg_1, …]`: `min_j σ(10 (c_q − c_j))`.
pub(crate) fn pairwise_score(cosines: &[f32]) -> f32 {
    cosines[1..]
        .iter()
        .map(|&cn| 1.0 / (1.0 + (-PAIRWISE_SCALE * (cosines[0] - cn)).exp()))
        .fold(1.0, f32::min)
}

/// Scores every cell (`[S·S]`, row-major `r·S + q`) for a unit-norm query embedding against unit-norm
/// negatives (at least one); `joint_scale` is the joint softmax's inverse temperature (the model's
/// [`VisionLanguage::logit_scale`]).
pub fn score_cells(
    vl: &VlChannels,
    query: &[f32],
    negatives: &[Vec<f32>],
    mode: ScoreMode,
    joint_scale: f32,
) -> Result<Vec<f32>> {
    let d = vl.dim();
    if negatives.is_empty() && mode != ScoreMode::Cosine {
        return Err(Error::Config(
            "at least one negative prompt is needed (scores are relative to them)".into(),
        ));
    }
    if query.len() != d || negatives.iter().any(|n| n.len() != d) {
        return Err(Error::Input(format!(
            "query and negatives must be {d}-d embeddings"
        )));
    }
    let cells = vl.count.len();
    let k = 1 + negatives.len();
    let mut prompts = Vec::with_capacity(k * d);
    prompts.extend_from_slice(query);
    for n in negatives {
        prompts.extend_from_slice(n);
    }
    // sims[k, cell] = Σ_c prompts[k, c] · vl[c, cell]
    let mut sims = vec![0f32; k * cells];
    crate::kernels::sgemm(
        k,
        cells,
        d,
        &prompts,
        d,
        &vl.data,
        cells,
        1,
        &mut sims,
        false,
        rayon::current_num_threads(),
    );
    let norms: Vec<f32> = if mode != ScoreMode::Joint {
        let mut n = vec![0f32; cells];
        for plane in vl.data.chunks_exact(cells) {
            for (acc, v) in n.iter_mut().zip(plane) {
                *acc += v * v;
            }
        }
        n.into_iter().map(|v| v.sqrt().max(1e-12)).collect()
    } else {
        Vec::new()
    };
    let mut col = vec![0f32; k];
    Ok((0..cells)
        .map(|cell| {
            if vl.count[cell] == 0 {
                return 0.0;
            }
            for (j, c) in col.iter_mut().enumerate() {
                *c = sims[j * cells + cell];
            }
            match mode {
                ScoreMode::Joint => joint_score(&col, joint_scale),
                ScoreMode::Pairwise => {
                    col.iter_mut().for_each(|c| *c /= norms[cell]);
                    pairwise_score(&col)
                }
                ScoreMode::Cosine => col[0] / norms[cell],
            }
        })
        .collect())
}

/// A goal on the map.
#[derive(Debug, Clone, Serialize)]
pub struct Goal {
    /// Cell `(row, column)`.
    pub cell: (usize, usize),
    /// Cell centre in the map frame, metres `(x, z)`.
    pub position_m: (f64, f64),
    /// 3-D goal pose (`camera_to_world`, row-major), facing from where the search started.
    pub goal_pose_world: [f64; 16],
    pub score: f32,
}

fn goal_at(map: &LatentMap, cell: usize, score: f32, from_m: (f64, f64)) -> Goal {
    let s = map.grid.size_cells;
    let (r, q) = (cell / s, cell % s);
    let (x, z) = map.grid.cell_center_m(r, q);
    let (dx, dz) = (x - from_m.0, z - from_m.1);
    let yaw = if dx.abs() + dz.abs() > 1e-9 {
        (-dx).atan2(-dz)
    } else {
        0.0
    };
    let pose: Pose = map.grid.goal_pose(r, q, yaw, &map.map_to_world);
    Goal {
        cell: (r, q),
        position_m: (x, z),
        goal_pose_world: pose_to_row_major(&pose),
        score,
    }
}

/// Candidates in order: the best cell with vision-language codes, then — after suppressing the cells within
/// `suppress_radius_m` of each found one — the next best while its score exceeds `threshold`, up to
/// `max_candidates`. Only observed cells count, whatever their score: cosine scores may all be negative (the
/// best of them is still the answer), and an unobserved cell's 0 is no score at all.
pub fn candidates(
    map: &LatentMap,
    scores: &[f32],
    cfg: &QueryConfig,
    from_m: (f64, f64),
) -> Vec<Goal> {
    let s = map.grid.size_cells;
    let observed = |cell: usize| {
        map.vl
            .as_ref()
            .is_some_and(|v| v.count.get(cell).is_some_and(|n| *n > 0))
    };
    let mut remaining: Vec<f32> = scores
        .iter()
        .enumerate()
        .map(|(cell, v)| {
            if observed(cell) {
                *v
            } else {
                f32::NEG_INFINITY
            }
        })
        .collect();
    let mut out = Vec::new();
    while out.len() < cfg.max_candidates.max(1) {
        let Some((best, &score)) = remaining
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
        else {
            break;
        };
        if score == f32::NEG_INFINITY || (!out.is_empty() && score <= cfg.threshold) {
            break;
        }
        out.push(goal_at(map, best, score, from_m));
        let (br, bq) = (best / s, best % s);
        let radius_cells = cfg.suppress_radius_m / map.grid.cell_size_m;
        for (cell, v) in remaining.iter_mut().enumerate() {
            let (dr, dq) = ((cell / s) as f64 - br as f64, (cell % s) as f64 - bq as f64);
            if (dr * dr + dq * dq).sqrt() <= radius_cells {
                *v = f32::NEG_INFINITY;
            }
        }
    }
    out
}

/// One answered query.
#[derive(Debug, Clone, Serialize)]
pub struct QueryResult {
    pub query: String,
    /// Where the search for this item started (map frame, metres).
    pub from_m: (f64, f64),
    pub candidates: Vec<Goal>,
    #[serde(skip)]
    pub scores: Vec<f32>,
}

impl QueryResult {
    /// The best goal, if any cell was observed.
    pub fn goal(&self) -> Option<&Goal> {
        self.candidates.first()
    }
}

/// Answers queries on maps built with one vision-language model; the negatives are embedded once.
pub struct Searcher<'a> {
    vl: &'a dyn VisionLanguage,
    cfg: QueryConfig,
    negatives: Vec<Vec<f32>>,
}

impl<'a> Searcher<'a> {
    /// Embeds the negative prompts once.
    pub fn new(vl: &'a dyn VisionLanguage, cfg: QueryConfig) -> Result<Self> {
        if cfg.negatives.is_empty() && cfg.mode != ScoreMode::Cosine {
            return Err(Error::Config(
                "at least one negative prompt is needed (the joint and pairwise scores are relative to them)"
                    .into(),
            ));
        }
        let refs: Vec<&str> = cfg.negatives.iter().map(|s| s.as_str()).collect();
        let negatives = if refs.is_empty() {
            Vec::new() // cosine: compares cells with the query alone
        } else {
            vl.embed_texts(&refs)?
        };
        Ok(Searcher { vl, cfg, negatives })
    }

    fn channels<'m>(&self, map: &'m LatentMap) -> Result<&'m VlChannels> {
        let vlc = map.vl.as_ref().ok_or_else(|| Error::NoVlChannels)?;
        vlc.identity.check_model(self.vl.identity(), "query")?;
        Ok(vlc)
    }

    /// Scores and candidates for one query embedding, scored with `mode`.
    pub fn search_embedding(
        &self,
        map: &LatentMap,
        label: &str,
        embedding: &[f32],
        mode: ScoreMode,
        from_m: (f64, f64),
    ) -> Result<QueryResult> {
        let vlc = self.channels(map)?;
        let scores = score_cells(vlc, embedding, &self.negatives, mode, self.vl.logit_scale())?;
        let candidates = candidates(map, &scores, &self.cfg, from_m);
        Ok(QueryResult {
            query: label.to_string(),
            from_m,
            candidates,
            scores,
        })
    }

    /// One text query.
    pub fn search_text(
        &self,
        map: &LatentMap,
        text: &str,
        from_m: (f64, f64),
    ) -> Result<QueryResult> {
        if text.trim().is_empty() {
            return Err(Error::Input("the query is empty".into()));
        }
        self.channels(map)?;
        let e = self.vl.embed_texts(&[text.trim()])?.remove(0);
        self.search_embedding(map, text.trim(), &e, self.cfg.mode, from_m)
    }

    /// A picture as the query, ranked by cosine similarity (see [`ScoreMode::Cosine`]).
    pub fn search_image(
        &self,
        map: &LatentMap,
        label: &str,
        image: &image::RgbImage,
        from_m: (f64, f64),
    ) -> Result<QueryResult> {
        self.channels(map)?;
        let e = self.vl.embed_image(image)?;
        self.search_embedding(map, label, &e, ScoreMode::Cosine, from_m)
    }

    /// Multi-object search: `"chair, couch, cabinet"` split on commas and searched in order, each from the
    /// previous goal (the first from `start_m`).
    pub fn search_sequence(
        &self,
        map: &LatentMap,
        text: &str,
        start_m: (f64, f64),
    ) -> Result<Vec<QueryResult>> {
        let items = split_list(text);
        if items.is_empty() {
            return Err(Error::Input("the query is empty".into()));
        }
        let mut from = start_m;
        let mut out = Vec::with_capacity(items.len());
        for item in items {
            let r = self.search_text(map, &item, from)?;
            if let Some(g) = r.goal() {
                from = g.position_m;
            }
            out.push(r);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn softmax_scores_stop_at_le_rnr_maps_threshold_cosines_do_not() {
        assert_eq!(default_threshold(ScoreMode::Joint), DEFAULT_THRESHOLD);
        assert_eq!(default_threshold(ScoreMode::Pairwise), DEFAULT_THRESHOLD);
        assert_eq!(default_threshold(ScoreMode::Cosine), f32::NEG_INFINITY);
    }

    use super::*;

    #[test]
    fn joint_softmax_by_hand() {
        // exp(100·0.3) / (exp(100·0.3) + exp(100·0.29) + exp(100·0.2)) = 1 / (1 + e^-1 + e^-10)
        let want = 1.0 / (1.0 + (-1.0f32).exp() + (-10.0f32).exp());
        assert!((joint_score(&[0.3, 0.29, 0.2], JOINT_SCALE) - want).abs() < 1e-6);
        assert!((joint_score(&[0.25, 0.25], JOINT_SCALE) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn pairwise_min_by_hand() {
        // min(σ(10·0.1), σ(10·(−0.05))) = σ(−0.5)
        let want = 1.0 / (1.0 + 0.5f32.exp());
        assert!((pairwise_score(&[0.3, 0.2, 0.35]) - want).abs() < 1e-6);
    }

    #[test]
    fn lists_split_and_trim() {
        assert_eq!(
            split_list(" chair, couch ,, cabinet "),
            vec!["chair", "couch", "cabinet"]
        );
        assert!(split_list(" , ").is_empty());
    }
}
