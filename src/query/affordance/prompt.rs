//! The prompt of an affordance request and how an answer is read.

use serde::Serialize;

#[allow(unused_imports)]
use super::*;

/// The system message: the paper's instruction, shortened for small models.
pub(crate) const SYSTEM_PROMPT: &str = "You are a home robot. List the rooms (bedroom, bathroom, kitchen, living room, \
dining room, office) and furniture of the house where the request can be done, comma-separated, nothing else. \
Never name places outside the house.";

/// Few-shot examples (request, answer). None of them is in the evaluation list of requests.
pub(crate) const FEW_SHOT: [(&str, &str); 4] = [
    ("Where can I brush my teeth?", "bathroom, sink"),
    ("I want to sit down", "chair, couch, living room"),
    ("Find me something to drink", "kitchen, refrigerator, cup"),
    ("Where can I make a sandwich?", "kitchen, dining table"),
];

/// A chat turn for OpenAI-style APIs.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct ChatMessage {
    pub role: &'static str,
    pub content: String,
}

/// The conversation sent to a chat model: system, the few-shot turns, then the request.
pub(crate) fn chat_messages(request: &str) -> Vec<ChatMessage> {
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
