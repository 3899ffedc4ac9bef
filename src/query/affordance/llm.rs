//! The LLMs that answer: an OpenAI-compatible server or the local model.

use std::time::Duration;

#[allow(unused_imports)]
use super::*;
use crate::{Error, Result};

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
        reply_content(&text).map_err(err)
    }
}

/// The assistant's text of a chat-completions reply body: `choices[0].message.content`.
pub(crate) fn reply_content(text: &str) -> std::result::Result<String, String> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("response is not JSON: {e}"))?;
    v["choices"][0]["message"]["content"]
        .as_str()
        .map(str::to_string)
        .ok_or_else(|| {
            format!(
                "no choices[0].message.content in {}",
                text.chars().take(300).collect::<String>()
            )
        })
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
