//! Affordance search (Le-RNR-Map §4.4): an LLM turns an indirect request ("where can I wash my hands?") into
//! places or objects of a house ("bathroom, sink"), which are then searched on the map in order.
//!
//! The prompt and the parsing of the answer live here, one place for every backend: a local GGUF model
//! ([`crate::models::llm::LocalLlm`], SmolLM2-135M-Instruct by default) or any OpenAI-compatible
//! chat-completions server ([`OpenAiChat`]).

mod llm;
mod prompt;
mod ranking;
mod requests;
#[cfg(test)]
mod tests;

pub(crate) use llm::reply_content;
pub use llm::*;
pub use prompt::*;
pub use ranking::*;
pub use requests::*;
