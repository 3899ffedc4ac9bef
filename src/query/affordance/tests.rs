//! Tests of the affordance module.

use super::*;

use crate::Result;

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
    let answer = "bed, sofa, bed, lamp, desk; chair and sofa, tv or sink, oven, toilet, bathtub";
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
