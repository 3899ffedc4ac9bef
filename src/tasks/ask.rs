//! `lernr ask` as a pipeline: an LLM lists places or objects for a request ("where can I wash my hands?"),
//! each is matched to the model's vocabulary and searched on the map, most relevant to the request first
//! ([`crate::query::affordance`]).

use serde::Serialize;

use crate::core::error::{Error, Result};
use crate::map::LatentMap;
use crate::query::affordance::{
    match_vocabulary, parse_answer, search_order, AffordanceLlm, RankedTarget,
};
use crate::query::{QueryConfig, QueryResult, Searcher};
use crate::vl::VisionLanguage;

/// How [`ask`] turns an answer into searches.
#[derive(Debug, Clone)]
pub struct AskConfig {
    /// Items whose best vocabulary match has a lower text cosine are searched as written.
    pub min_match: f32,
    /// Search the items in the LLM's order (off: the targets most relevant to the request first, by the text
    /// model's cosine with it).
    pub llm_order: bool,
    /// Scores of the searches ([`QueryConfig::for_model`]; one candidate per target).
    pub query: QueryConfig,
}

/// Default of [`AskConfig::min_match`].
pub const DEFAULT_MIN_MATCH: f32 = 0.45;

impl AskConfig {
    /// The defaults for `vl`: [`DEFAULT_MIN_MATCH`], relevance order, the model's own scores.
    pub fn for_model(vl: &dyn VisionLanguage) -> Self {
        AskConfig {
            min_match: DEFAULT_MIN_MATCH,
            llm_order: false,
            query: QueryConfig::for_model(vl, None, None),
        }
    }
}

/// One target of an answer and what the map search found for it.
#[derive(Debug, Clone, Serialize)]
pub struct AskTarget {
    /// The answer's item.
    pub item: String,
    /// Its vocabulary match and the match's text cosine, if one was close enough.
    pub matched: Option<(String, f32)>,
    /// What was searched: the match, or the item itself.
    pub searched: String,
    /// Text cosine of `searched` with the request.
    pub relevance: f32,
    /// The search, from the previous target found (the first from the robot's last pose).
    #[serde(skip)]
    pub result: QueryResult,
}

/// What [`ask`] found.
#[derive(Debug, Clone, Serialize)]
pub struct AskOutcome {
    pub request: String,
    /// The LLM's answer as given.
    pub answer: String,
    pub llm_seconds: f64,
    /// In search order.
    pub targets: Vec<AskTarget>,
}

impl AskOutcome {
    /// The first target found on the map (the most relevant one unless the LLM's order was kept).
    pub fn first_found(&self) -> Option<&AskTarget> {
        self.targets.iter().find(|t| t.result.goal().is_some())
    }
}

/// Asks `llm` for what serves `request`, matches its items to the household model's object classes (when the
/// map's model is the household one; CLIP searches the items as written), orders them and searches each on
/// `map`, each search starting at the previous goal found — the first at the robot's last pose
/// ([`crate::planning::start_position_m`]). `on_answer` sees the answer before the searches.
pub fn ask(
    map: &LatentMap,
    vl: &dyn VisionLanguage,
    llm: &mut AffordanceLlm,
    request: &str,
    cfg: &AskConfig,
    on_answer: &dyn Fn(&str, f64),
) -> Result<AskOutcome> {
    let mut from = crate::planning::start_position_m(map, None)?;
    let t0 = std::time::Instant::now();
    let answer = llm.answer(request)?;
    let llm_seconds = t0.elapsed().as_secs_f64();
    on_answer(&answer, llm_seconds);
    let items = parse_answer(&answer);
    if items.is_empty() {
        return Err(Error::Llm(format!(
            "the answer names no place or object: \"{}\"",
            answer.trim()
        )));
    }
    // The household model knows its training labels: match each item to the nearest object class by text.
    let vocabulary: Vec<String> = if vl.identity().backend == "household" {
        crate::core::labels::ObjectClass::ALL
            .iter()
            .map(|c| c.phrase())
            .collect()
    } else {
        Vec::new()
    };
    let matched = if vocabulary.is_empty() {
        items.iter().map(|i| (i.clone(), None)).collect()
    } else {
        let ie = vl.embed_texts(&refs(&items))?;
        let ve = vl.embed_texts(&refs(&vocabulary))?;
        match_vocabulary(&items, &ie, &vocabulary, &ve, cfg.min_match)
    };
    let ranked = search_order(vl, request, &matched, cfg.llm_order)?;
    let searcher = Searcher::new(
        vl,
        QueryConfig {
            max_candidates: 1,
            ..cfg.query.clone()
        },
    )?;
    let mut targets = Vec::new();
    for RankedTarget {
        item,
        target,
        relevance,
    } in ranked
    {
        let m = matched
            .iter()
            .find(|(i, _)| *i == item)
            .and_then(|(_, m)| m.clone());
        let result = searcher.search_text(map, &target, from)?;
        if let Some(g) = result.goal() {
            from = g.position_m;
        }
        targets.push(AskTarget {
            item,
            matched: m,
            searched: target,
            relevance,
            result,
        });
    }
    Ok(AskOutcome {
        request: request.to_string(),
        answer,
        llm_seconds,
        targets,
    })
}

fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}
