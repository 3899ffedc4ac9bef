//! all-MiniLM-L6-v2 text tower: parity with candle-transformers' independent BERT on the same weights, and the
//! sentence-embedding behaviour the household model relies on.

mod common;

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use lernr::models::minilm::MiniLmTextTower;

/// `$LERNR_MINILM`, else `models/minilm` (scripts/fetch-minilm.sh).
fn minilm_dir() -> Option<PathBuf> {
    common::model_dir(
        "LERNR_MINILM",
        "models/minilm",
        "model.safetensors",
        "run scripts/fetch-minilm.sh",
    )
}

fn cosine(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[test]
fn matches_candle_transformers_bert_with_mean_pooling() {
    let Some(dir) = minilm_dir() else { return };
    let tower = MiniLmTextTower::load(&dir).unwrap();
    let texts = [
        "a couch",
        "where can I wash my hands?",
        "a cup of coffee on the dining table",
    ];
    let ours = tower.embed_texts(&texts).unwrap();

    let config: candle_transformers::models::bert::Config =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    // SAFETY: read-only memory map of a file nobody writes during the test.
    let vb = unsafe {
        VarBuilder::from_mmaped_safetensors(
            &[dir.join("model.safetensors")],
            DType::F32,
            &Device::Cpu,
        )
    }
    .unwrap();
    let bert = candle_transformers::models::bert::BertModel::load(vb, &config).unwrap();
    let mut max_diff = 0f32;
    for (text, mine) in texts.iter().zip(&ours) {
        let ids = tower.tokenizer.encode(text).unwrap();
        let n = ids.len();
        let input = Tensor::new(ids.as_slice(), &Device::Cpu)
            .unwrap()
            .unsqueeze(0)
            .unwrap();
        let types = input.zeros_like().unwrap();
        let hidden = bert
            .forward(&input, &types, None)
            .unwrap()
            .squeeze(0)
            .unwrap(); // [T, 384]
        let mean = (hidden.sum(0).unwrap() / n as f64).unwrap();
        let norm = mean
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .sqrt()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        let reference: Vec<f32> = mean
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|v| v / norm)
            .collect();
        assert_eq!(reference.len(), 384);
        for (a, b) in mine.iter().zip(&reference) {
            max_diff = max_diff.max((a - b).abs());
        }
    }
    eprintln!("max |ours - candle-transformers| = {max_diff:e}");
    assert!(max_diff < 1e-5, "max diff {max_diff}");
}

#[test]
fn padding_in_a_batch_changes_nothing_and_synonyms_are_close() {
    let Some(dir) = minilm_dir() else { return };
    let tower = MiniLmTextTower::load(&dir).unwrap();
    let batch = tower
        .embed_texts(&["a sofa", "a television set in the living room", "a toilet"])
        .unwrap();
    let single = tower.embed_texts(&["a sofa"]).unwrap();
    let diff = batch[0]
        .iter()
        .zip(&single[0])
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(diff < 1e-5, "padding leaked into a shorter row: {diff}");
    let norm: f32 = single[0].iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5);
    let e = tower
        .embed_texts(&[
            "couch",
            "sofa",
            "settee",
            "toilet",
            "refrigerator",
            "fridge",
        ])
        .unwrap();
    assert!(
        cosine(&e[0], &e[1]) > cosine(&e[0], &e[3]) + 0.2,
        "couch ~ sofa more than toilet"
    );
    eprintln!(
        "couch~settee {:.3}, couch~refrigerator {:.3}",
        cosine(&e[0], &e[2]),
        cosine(&e[0], &e[4])
    );
    assert!(
        cosine(&e[4], &e[5]) > 0.6,
        "refrigerator ~ fridge: {}",
        cosine(&e[4], &e[5])
    );
    assert!(tower.embed_texts(&[]).is_err());
}

/// BERT's uncased WordPiece written independently from its definition (Devlin et al., Google's
/// `tokenization.py`): lower-case, split on whitespace and around punctuation, then greedy longest-match-first
/// subwords with `##` continuations, `[UNK]` for words that do not split; ids are line numbers of `vocab.txt`
/// (the tokenizer under test reads `tokenizer.json` instead). ASCII input only.
fn reference_wordpiece(vocab_txt: &str, text: &str) -> Vec<u32> {
    let vocab: std::collections::HashMap<&str, u32> = vocab_txt
        .lines()
        .enumerate()
        .map(|(i, w)| (w, i as u32))
        .collect();
    let mut words: Vec<String> = Vec::new();
    for chunk in text.to_lowercase().split_whitespace() {
        let mut word = String::new();
        for ch in chunk.chars() {
            if ch.is_ascii_punctuation() {
                if !word.is_empty() {
                    words.push(std::mem::take(&mut word));
                }
                words.push(ch.to_string());
            } else {
                word.push(ch);
            }
        }
        if !word.is_empty() {
            words.push(word);
        }
    }
    let mut ids = vec![vocab["[CLS]"]];
    for word in &words {
        let mut pieces = Vec::new();
        let mut start = 0;
        while start < word.len() {
            let piece = (start + 1..=word.len()).rev().find_map(|end| {
                let sub = &word[start..end];
                let key = if start == 0 {
                    sub.to_string()
                } else {
                    format!("##{sub}")
                };
                vocab.get(key.as_str()).map(|&id| (id, end))
            });
            match piece {
                Some((id, end)) => {
                    pieces.push(id);
                    start = end;
                }
                None => {
                    pieces = vec![vocab["[UNK]"]];
                    break;
                }
            }
        }
        ids.extend(pieces);
    }
    ids.push(vocab["[SEP]"]);
    ids
}

/// The tokenizer gives the token ids BERT's uncased vocabulary defines: the ids Hugging Face's BERT
/// documentation prints for "Hello, my dog is cute", and those of an independent WordPiece over `vocab.txt` for
/// household phrases with capitals, punctuation, subwords and digits.
#[test]
fn token_ids_match_an_independent_wordpiece() {
    let Some(dir) = minilm_dir() else { return };
    let tower = MiniLmTextTower::load(&dir).unwrap();
    assert_eq!(
        tower.tokenizer.encode("Hello, my dog is cute").unwrap(),
        vec![101, 7592, 1010, 2026, 3899, 2003, 10140, 102]
    );
    let vocab = std::fs::read_to_string(dir.join("vocab.txt")).unwrap();
    for text in [
        "a couch",
        "Where can I wash my hands?",
        "a refrigerator, a bathtub and a TV-stand.",
        "the potted plant next to the armchair",
        "2 nightstands; 1 wardrobe!",
        "xqzvlk glorptastic",
    ] {
        let want = reference_wordpiece(&vocab, text);
        let got = tower.tokenizer.encode(text).unwrap();
        assert_eq!(got, want, "{text}");
    }
    // Subwords are really exercised: "bathtub" is not one token of the vocabulary.
    assert!(reference_wordpiece(&vocab, "bathtub").len() > 3);
}
