//! From answer items to search targets: vocabulary matching and relevance order.

use serde::Serialize;

#[allow(unused_imports)]
use super::*;
use crate::{Error, Result};

/// Matches answer items to a vocabulary by text-embedding cosine: for each item the best vocabulary entry
/// and its cosine (embeddings unit-norm). Items below `min_cosine` map to None (kept as free text).
pub fn match_vocabulary(
    items: &[String],
    item_embeddings: &[Vec<f32>],
    vocabulary: &[String],
    vocabulary_embeddings: &[Vec<f32>],
    min_cosine: f32,
) -> Vec<(String, Option<(String, f32)>)> {
    items
        .iter()
        .zip(item_embeddings)
        .map(|(item, e)| {
            let best = vocabulary
                .iter()
                .zip(vocabulary_embeddings)
                .map(|(v, ve)| (v, e.iter().zip(ve).map(|(a, b)| a * b).sum::<f32>()))
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let m = best
                .filter(|(_, c)| *c >= min_cosine)
                .map(|(v, c)| (v.clone(), c));
            (item.clone(), m)
        })
        .collect()
}

/// One search target of an answer: the answer's `item`, the `target` searched for it (its vocabulary match, or
/// the item itself), and `relevance`, the text-embedding cosine of the target with the request.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RankedTarget {
    pub item: String,
    pub target: String,
    pub relevance: f32,
}

/// The distinct targets of matched answer items (see [`match_vocabulary`]; unmatched items stand for
/// themselves) in the answer's order, each from its first item, with its relevance: the cosine of the target's
/// embedding with the request's (`embed(target)` gives unit-norm embeddings).
pub(crate) fn score_targets(
    matched: &[(String, Option<(String, f32)>)],
    request_embedding: &[f32],
    mut embed: impl FnMut(&[&str]) -> Result<Vec<Vec<f32>>>,
) -> Result<Vec<RankedTarget>> {
    let mut out: Vec<RankedTarget> = Vec::new();
    for (item, m) in matched {
        let target = m.as_ref().map_or(item, |(v, _)| v);
        if !out.iter().any(|t| &t.target == target) {
            out.push(RankedTarget {
                item: item.clone(),
                target: target.clone(),
                relevance: 0.0,
            });
        }
    }
    if out.is_empty() {
        return Ok(out);
    }
    let refs: Vec<&str> = out.iter().map(|t| t.target.as_str()).collect();
    let embeddings = embed(&refs)?;
    if embeddings.len() != out.len() {
        return Err(Error::Input(format!(
            "{} target embeddings for {} targets",
            embeddings.len(),
            out.len()
        )));
    }
    for (t, e) in out.iter_mut().zip(&embeddings) {
        t.relevance = e.iter().zip(request_embedding).map(|(a, b)| a * b).sum();
    }
    Ok(out)
}

/// [`score_targets`], most relevant to the request first (ties in the answer's order). The LLM proposes, the
/// text model orders: "kitchen, oven" for "where can I bake a cake?" searches the oven (cosine 0.44 with the
/// request under MiniLM) before the kitchen cabinet that "kitchen" matches (0.20).
pub(crate) fn order_by_relevance(
    matched: &[(String, Option<(String, f32)>)],
    request_embedding: &[f32],
    embed: impl FnMut(&[&str]) -> Result<Vec<Vec<f32>>>,
) -> Result<Vec<RankedTarget>> {
    let mut out = score_targets(matched, request_embedding, embed)?;
    // Stable: equal relevance keeps the answer's order.
    out.sort_by(|a, b| b.relevance.total_cmp(&a.relevance));
    Ok(out)
}

/// The order `lernr ask` searches in: the request and the targets embedded by `vl`'s text model, then
/// `order_by_relevance`, or with `answer_order` `score_targets`'s order of the answer.
pub fn search_order(
    vl: &dyn crate::vl::VisionLanguage,
    request: &str,
    matched: &[(String, Option<(String, f32)>)],
    answer_order: bool,
) -> Result<Vec<RankedTarget>> {
    let request_embedding = vl.embed_texts(&[request])?.remove(0);
    let embed = |t: &[&str]| vl.embed_texts(t);
    if answer_order {
        score_targets(matched, &request_embedding, embed)
    } else {
        order_by_relevance(matched, &request_embedding, embed)
    }
}
