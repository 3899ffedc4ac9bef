//! Affordance search (Le-RNR-Map §4.4): an LLM turns an indirect request ("where can I wash my hands?") into
//! places or objects of a house ("bathroom, sink"), which are then searched on the map in order.
//!
//! The prompt and the parsing of the answer live here, one place for every backend: a local GGUF model
//! ([`crate::models::llm::LocalLlm`], SmolLM2-135M-Instruct by default) or any OpenAI-compatible
//! chat-completions server ([`OpenAiChat`]).

use std::time::Duration;

use serde::Serialize;

use crate::{Error, Result};

/// The system message: the paper's instruction, shortened for small models.
pub const SYSTEM_PROMPT: &str = "You are a home robot. List the rooms (bedroom, bathroom, kitchen, living room, \
dining room, office) and furniture of the house where the request can be done, comma-separated, nothing else. \
Never name places outside the house.";

/// Few-shot examples (request, answer). None of them is in the evaluation list of requests.
pub const FEW_SHOT: [(&str, &str); 4] = [
    ("Where can I brush my teeth?", "bathroom, sink"),
    ("I want to sit down", "chair, couch, living room"),
    ("Find me something to drink", "kitchen, refrigerator, cup"),
    ("Where can I make a sandwich?", "kitchen, dining table"),
];

/// A chat turn for OpenAI-style APIs.
#[derive(Debug, Clone, Serialize)]
pub struct ChatMessage {
    pub role: &'static str,
    pub content: String,
}

/// The conversation sent to a chat model: system, the few-shot turns, then the request.
pub fn chat_messages(request: &str) -> Vec<ChatMessage> {
    let mut out = vec![ChatMessage {
        role: "system",
        content: SYSTEM_PROMPT.into(),
    }];
    for (q, a) in FEW_SHOT {
        out.push(ChatMessage {
            role: "user",
            content: q.into(),
        });
        out.push(ChatMessage {
            role: "assistant",
            content: a.into(),
        });
    }
    out.push(ChatMessage {
        role: "user",
        content: request.trim().into(),
    });
    out
}

/// The same conversation in ChatML (SmolLM2, Qwen), ending with the assistant's open turn.
pub fn chatml_prompt(request: &str) -> String {
    let mut s = String::new();
    for m in chat_messages(request) {
        s.push_str(&format!(
            "<|im_start|>{}\n{}<|im_end|>\n",
            m.role, m.content
        ));
    }
    s.push_str("<|im_start|>assistant\n");
    s
}

/// Items of an answer: its first non-empty line split on commas (and "and"/"or"/semicolons), trimmed of
/// list markers, articles and punctuation, lower-cased, empty and duplicate items dropped, at most 8.
pub fn parse_answer(answer: &str) -> Vec<String> {
    let line = answer
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .unwrap_or("");
    let mut out: Vec<String> = Vec::new();
    for raw in line
        .split([',', ';'])
        .flat_map(|p| p.split(" and "))
        .flat_map(|p| p.split(" or "))
    {
        let mut item = raw
            .trim()
            .trim_start_matches(|c: char| {
                c == '-' || c == '*' || c.is_ascii_digit() || c == '.' || c == ')'
            })
            .trim()
            .trim_end_matches(['.', '!', '?'])
            .trim()
            .to_lowercase();
        for article in ["a ", "an ", "the "] {
            if let Some(rest) = item.strip_prefix(article) {
                item = rest.to_string();
            }
        }
        if !item.is_empty() && item.len() <= 40 && !out.contains(&item) {
            out.push(item);
        }
        if out.len() == 8 {
            break;
        }
    }
    out
}

/// An OpenAI-compatible chat-completions endpoint.
#[derive(Debug, Clone)]
pub struct OpenAiChat {
    /// Base URL up to `/v1` (e.g. `http://127.0.0.1:8080/v1`); `/chat/completions` is appended.
    pub base_url: String,
    pub model: String,
    pub api_key: Option<String>,
    pub timeout: Duration,
}

impl OpenAiChat {
    /// From `$OPENAI_BASE_URL` (default `https://api.openai.com/v1`), `$OPENAI_MODEL` (default
    /// `gpt-3.5-turbo`, the paper's) and `$OPENAI_API_KEY`.
    pub fn from_env() -> Self {
        OpenAiChat {
            base_url: std::env::var("OPENAI_BASE_URL")
                .unwrap_or_else(|_| "https://api.openai.com/v1".into()),
            model: std::env::var("OPENAI_MODEL").unwrap_or_else(|_| "gpt-3.5-turbo".into()),
            api_key: std::env::var("OPENAI_API_KEY")
                .ok()
                .filter(|k| !k.is_empty()),
            timeout: Duration::from_secs(30),
        }
    }

    /// Sends the request's conversation; returns the assistant's text.
    pub fn answer(&self, request: &str) -> Result<String> {
        let url = format!("{}/chat/completions", self.base_url.trim_end_matches('/'));
        let body = serde_json::json!({
            "model": self.model,
            "messages": chat_messages(request),
            "temperature": 0,
            "max_tokens": 48,
        });
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .timeout_global(Some(self.timeout))
            .http_status_as_error(false)
            .build()
            .into();
        let mut req = agent.post(&url).header("Content-Type", "application/json");
        if let Some(key) = &self.api_key {
            req = req.header("Authorization", &format!("Bearer {key}"));
        }
        let err = |msg: String| Error::Llm(format!("chat completions at {url}: {msg}"));
        let mut resp = req
            .send(body.to_string().as_bytes())
            .map_err(|e| err(format!("request failed: {e}")))?;
        let status = resp.status().as_u16();
        let text = resp
            .body_mut()
            .read_to_string()
            .map_err(|e| err(format!("cannot read the response: {e}")))?;
        if status != 200 {
            return Err(err(format!(
                "HTTP {status}: {}",
                text.chars().take(300).collect::<String>()
            )));
        }
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| err(format!("response is not JSON: {e}")))?;
        v["choices"][0]["message"]["content"]
            .as_str()
            .map(str::to_string)
            .ok_or_else(|| {
                err(format!(
                    "no choices[0].message.content in {}",
                    text.chars().take(300).collect::<String>()
                ))
            })
    }
}

/// An LLM backend for affordance requests.
pub enum AffordanceLlm {
    Local(Box<crate::models::llm::LocalLlm>),
    OpenAi(OpenAiChat),
}

impl AffordanceLlm {
    /// The raw answer to a request.
    pub fn answer(&mut self, request: &str) -> Result<String> {
        if request.trim().is_empty() {
            return Err(Error::Input("the request is empty".into()));
        }
        match self {
            AffordanceLlm::Local(llm) => llm.complete(&chatml_prompt(request), 32, true),
            AffordanceLlm::OpenAi(chat) => chat.answer(request),
        }
    }
}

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
pub fn score_targets(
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
pub fn order_by_relevance(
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
/// [`order_by_relevance`], or with `answer_order` [`score_targets`]'s order of the answer.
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

/// The 20 affordance requests of the evaluation, each with the answers accepted for it (object classes,
/// their synonyms and rooms where the request is done).
pub const EVAL_REQUESTS: [(&str, &[&str]); 20] = [
    (
        "Where can I wash my hands?",
        &["bathroom", "sink", "washbasin", "kitchen", "basin"],
    ),
    ("I want to take a nap", &["bedroom", "bed", "couch", "sofa"]),
    ("Where can I cook dinner?", &["kitchen", "oven", "stove"]),
    (
        "I want to watch a movie",
        &["living room", "tv", "television", "couch", "sofa"],
    ),
    (
        "Where do I keep food cold?",
        &["refrigerator", "fridge", "kitchen", "freezer"],
    ),
    (
        "I want to read a book",
        &[
            "bookshelf",
            "bookcase",
            "library",
            "couch",
            "sofa",
            "armchair",
            "bed",
            "lamp",
            "desk",
            "living room",
            "study",
        ],
    ),
    (
        "Where can I take a bath?",
        &["bathroom", "bathtub", "bath", "tub"],
    ),
    (
        "I need to use the toilet",
        &["bathroom", "toilet", "restroom", "lavatory"],
    ),
    ("Where can I sleep tonight?", &["bedroom", "bed"]),
    (
        "Where can I eat breakfast?",
        &["kitchen", "dining room", "dining table", "table"],
    ),
    (
        "I want a cup of coffee",
        &["kitchen", "cup", "mug", "coffee maker", "coffee machine"],
    ),
    (
        "Where can I work on my laptop?",
        &["desk", "office", "study", "table", "dining table"],
    ),
    (
        "Where can I hang my clothes?",
        &["wardrobe", "closet", "bedroom"],
    ),
    (
        "I want to water the plants",
        &[
            "potted plant",
            "plant",
            "plants",
            "garden",
            "balcony",
            "houseplant",
        ],
    ),
    (
        "Where can I sit with friends?",
        &[
            "living room",
            "couch",
            "sofa",
            "chair",
            "dining table",
            "dining room",
        ],
    ),
    ("Where can I bake a cake?", &["kitchen", "oven"]),
    ("I need more light to see", &["lamp", "light", "window"]),
    (
        "Where can I put my books?",
        &[
            "bookshelf",
            "bookcase",
            "shelf",
            "shelves",
            "library",
            "study",
        ],
    ),
    (
        "Where can I wash the dishes?",
        &["kitchen", "sink", "dishwasher"],
    ),
    (
        "I want to relax after a long day at work",
        &[
            "living room",
            "couch",
            "sofa",
            "bedroom",
            "bed",
            "armchair",
            "bathtub",
        ],
    ),
];

/// Whether any item of an answer is acceptable: an item equals an accepted answer, or contains one as whole
/// words ("kitchen sink" accepts "sink", "the living room" "living room"). Only in that direction: a part of an
/// accepted answer is not accepted ("room" for "living room"), nor are parts of words ("bath" for "bathtub").
pub fn acceptable(items: &[String], accepted: &[&str]) -> bool {
    items.iter().any(|item| {
        accepted.iter().any(|a| {
            let words: Vec<&str> = item.split_whitespace().collect();
            item == a
                || words
                    .windows(a.split_whitespace().count().max(1))
                    .any(|w| w.join(" ") == *a)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn answers_parse_into_clean_items() {
        assert_eq!(parse_answer("bathroom, sink"), vec!["bathroom", "sink"]);
        assert_eq!(
            parse_answer("  \n1. The Kitchen; a fridge and the oven.\nmore text"),
            vec!["kitchen", "fridge", "oven"]
        );
        assert_eq!(parse_answer("bed, bed, , Bed"), vec!["bed"]);
        assert!(parse_answer("").is_empty());
    }

    #[test]
    fn chatml_has_system_shots_and_open_turn() {
        let p = chatml_prompt("where can I sleep?");
        assert!(p.starts_with("<|im_start|>system\n"));
        assert_eq!(p.matches("<|im_start|>user").count(), FEW_SHOT.len() + 1);
        assert!(p.ends_with("where can I sleep?<|im_end|>\n<|im_start|>assistant\n"));
    }

    #[test]
    fn targets_are_deduplicated_and_ordered_by_relevance() {
        // "kitchen" and "cupboard" both match "kitchen cabinet"; "oven" is itself; "garden" is unmatched.
        let matched = vec![
            (
                "kitchen".to_string(),
                Some(("kitchen cabinet".to_string(), 0.5)),
            ),
            ("oven".to_string(), Some(("oven".to_string(), 1.0))),
            (
                "cupboard".to_string(),
                Some(("kitchen cabinet".to_string(), 0.7)),
            ),
            ("garden".to_string(), None),
        ];
        // Unit vectors in 2-d: the request along x; oven at 60° (cos 0.5), kitchen cabinet at 90° (cos 0),
        // garden at 60° too (a tie with the oven: the answer's order decides).
        let request = [1.0f32, 0.0];
        let s3 = 3f32.sqrt() / 2.0;
        let embed = |texts: &[&str]| -> Result<Vec<Vec<f32>>> {
            Ok(texts
                .iter()
                .map(|t| match *t {
                    "oven" => vec![0.5, s3],
                    "garden" => vec![0.5, -s3],
                    _ => vec![0.0, 1.0],
                })
                .collect())
        };
        let ranked = order_by_relevance(&matched, &request, embed).unwrap();
        let got: Vec<(&str, &str)> = ranked
            .iter()
            .map(|t| (t.item.as_str(), t.target.as_str()))
            .collect();
        assert_eq!(
            got,
            vec![
                ("oven", "oven"),
                ("garden", "garden"),
                ("kitchen", "kitchen cabinet")
            ]
        );
        assert!((ranked[0].relevance - 0.5).abs() < 1e-6);
        assert!(ranked[2].relevance.abs() < 1e-6);
        // A backend that returns the wrong number of embeddings is an error, not a silent truncation.
        let short = |_: &[&str]| -> Result<Vec<Vec<f32>>> { Ok(vec![vec![1.0, 0.0]]) };
        assert!(order_by_relevance(&matched, &request, short).is_err());
        assert!(order_by_relevance(&[], &request, short).unwrap().is_empty());
    }

    #[test]
    fn acceptance_by_word() {
        let accepted: &[&str] = &["sink", "living room"];
        assert!(acceptable(&["kitchen sink".into()], accepted));
        assert!(acceptable(&["the living room".into()], accepted));
        assert!(!acceptable(&["sinkhole".into(), "room".into()], accepted));
    }

    /// Splitting on " or " (not inside words), list markers "*", "2)", "-", the articles "a", "an", "the",
    /// trailing "!", "?", "." and upper case; a numbered list on several lines gives its first line only.
    #[test]
    fn answers_lose_markers_articles_and_punctuation() {
        assert_eq!(
            parse_answer(
                "* Bedroom or the Living Room, 2) an Armchair!, - desk?, the front door, a candle stand."
            ),
            vec![
                "bedroom",
                "living room",
                "armchair",
                "desk",
                "front door",
                "candle stand"
            ]
        );
        assert_eq!(parse_answer("\n1) Kitchen\n2) Bathroom\n"), vec!["kitchen"]);
    }

    /// Items of more than 40 bytes are dropped, 40 kept, measured after the article is stripped.
    #[test]
    fn answers_drop_items_over_40_bytes() {
        let forty = "x".repeat(40);
        let answer = format!("{forty}y, the {forty}, sofa, {forty}");
        assert_eq!(parse_answer(&answer), vec![forty.clone(), "sofa".into()]);
    }

    /// An answer with 12 items (2 of them repeats) gives exactly its first 8 distinct items.
    #[test]
    fn answers_keep_the_first_8_distinct_items() {
        let answer =
            "bed, sofa, bed, lamp, desk; chair and sofa, tv or sink, oven, toilet, bathtub";
        assert_eq!(
            parse_answer(answer),
            vec!["bed", "sofa", "lamp", "desk", "chair", "tv", "sink", "oven"]
        );
    }

    /// A vocabulary entry whose cosine equals the cut-off or is one f32 step above matches; one step below
    /// does not (the item is kept with None).
    #[test]
    fn vocabulary_cutoff_is_inclusive() {
        // Unit vectors against the entry (1, 0): the cosine is exactly their first coordinate.
        let unit = |c: f32| vec![c, (1.0 - c * c).sqrt()];
        let at = 0.5f32;
        let above = f32::from_bits(at.to_bits() + 1);
        let below = f32::from_bits(at.to_bits() - 1);
        let items: Vec<String> = ["at", "above", "below"].map(String::from).to_vec();
        let got = match_vocabulary(
            &items,
            &[unit(at), unit(above), unit(below)],
            &["sofa".to_string()],
            &[vec![1.0, 0.0]],
            0.5,
        );
        assert_eq!(
            got,
            vec![
                ("at".to_string(), Some(("sofa".to_string(), at))),
                ("above".to_string(), Some(("sofa".to_string(), above))),
                ("below".to_string(), None),
            ]
        );
    }

    /// Of several entries the one of highest cosine is taken (even if not first or last); an item whose
    /// best is under the cut-off maps to None; the items keep their order.
    #[test]
    fn vocabulary_match_takes_the_best_entry() {
        let vocabulary: Vec<String> = ["chair", "sofa", "bed", "lamp"].map(String::from).to_vec();
        // Cosines with (1, 0, 0): chair 0, sofa 0.6, bed 0.8, lamp -1; with (0, 0.6, -0.8): chair 0.6,
        // sofa 0.48, bed -0.48, lamp 0.
        let vocabulary_embeddings = [
            vec![0.0, 1.0, 0.0],
            vec![0.6, 0.8, 0.0],
            vec![0.8, 0.0, 0.6],
            vec![-1.0, 0.0, 0.0],
        ];
        let items: Vec<String> = ["bunk", "stool"].map(String::from).to_vec();
        let got = match_vocabulary(
            &items,
            &[vec![1.0, 0.0, 0.0], vec![0.0, 0.6, -0.8]],
            &vocabulary,
            &vocabulary_embeddings,
            0.7,
        );
        assert_eq!(
            got,
            vec![
                ("bunk".to_string(), Some(("bed".to_string(), 0.8))),
                ("stool".to_string(), None),
            ]
        );
        let got = match_vocabulary(
            &items[1..],
            &[vec![0.0, 0.6, -0.8]],
            &vocabulary,
            &vocabulary_embeddings,
            0.5,
        );
        assert_eq!(
            got,
            vec![("stool".to_string(), Some(("chair".to_string(), 0.6)))]
        );
    }

    /// An empty vocabulary matches nothing, whatever the cut-off: every item is kept, with None.
    #[test]
    fn empty_vocabulary_matches_nothing() {
        let items: Vec<String> = ["sink", "oven"].map(String::from).to_vec();
        let got = match_vocabulary(
            &items,
            &[vec![1.0, 0.0], vec![0.0, 1.0]],
            &[],
            &[],
            f32::NEG_INFINITY,
        );
        assert_eq!(
            got,
            vec![("sink".to_string(), None), ("oven".to_string(), None)]
        );
    }

    /// Accepted answers count inside an item as whole words, multi-word ones too; a part of an accepted answer
    /// ("room", "dining", "bath" for "bathtub") is not accepted, nor is an empty answer.
    #[test]
    fn acceptance_is_one_way_and_by_whole_words() {
        let accepted: &[&str] = &["living room", "dining table", "bathtub"];
        assert!(acceptable(&["big living room sofa".into()], accepted));
        assert!(acceptable(
            &["garden".into(), "the dining table".into()],
            accepted
        ));
        assert!(acceptable(&["bathtub".into()], accepted));
        assert!(!acceptable(
            &[
                "room".into(),
                "dining".into(),
                "bath".into(),
                "table".into()
            ],
            accepted
        ));
        assert!(!acceptable(&["living".into(), "room".into()], accepted));
        assert!(!acceptable(&[], accepted));
    }

    #[test]
    fn few_shot_examples_are_not_evaluation_requests() {
        for (q, _) in FEW_SHOT {
            assert!(EVAL_REQUESTS
                .iter()
                .all(|(r, _)| !r.eq_ignore_ascii_case(q)));
        }
    }
}
