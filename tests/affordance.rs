//! The OpenAI-compatible chat backend against a tiny HTTP server started on 127.0.0.1: the request it sends,
//! the answer it parses, HTTP errors and timeouts. The local LLM's stop rules, when it is fetched.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::time::Duration;

use lernr::models::llm::LocalLlm;
use lernr::query::affordance::{chatml_prompt, parse_answer, OpenAiChat};

/// Serves one connection with `status` and `body`; returns the address and a handle yielding the request
/// (head + body) it received.
fn serve_once(
    status: u16,
    body: &'static str,
    delay: Duration,
) -> (String, std::thread::JoinHandle<String>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let handle = std::thread::spawn(move || {
        let (stream, _) = listener.accept().unwrap();
        let mut reader = BufReader::new(stream.try_clone().unwrap());
        let mut head = String::new();
        let mut length = 0usize;
        loop {
            let mut line = String::new();
            reader.read_line(&mut line).unwrap();
            if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                length = v.trim().parse().unwrap();
            }
            head.push_str(&line);
            if line == "\r\n" || line.is_empty() {
                break;
            }
        }
        let mut payload = vec![0u8; length];
        reader.read_exact(&mut payload).unwrap();
        std::thread::sleep(delay);
        let mut stream = stream;
        let _ = write!(
            stream,
            "HTTP/1.1 {status} X\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        );
        head + &String::from_utf8_lossy(&payload)
    });
    (addr, handle)
}

fn client(addr: &str, timeout: Duration) -> OpenAiChat {
    OpenAiChat {
        base_url: format!("http://{addr}/v1"),
        model: "tiny-test-model".into(),
        api_key: Some("secret-key".into()),
        timeout,
    }
}

#[test]
fn chat_completions_round_trip() {
    let (addr, server) = serve_once(
        200,
        r#"{"choices":[{"message":{"role":"assistant","content":"bathroom, sink"}}]}"#,
        Duration::ZERO,
    );
    let answer = client(&addr, Duration::from_secs(5))
        .answer("Where can I wash my hands?")
        .unwrap();
    assert_eq!(answer, "bathroom, sink");
    assert_eq!(parse_answer(&answer), vec!["bathroom", "sink"]);
    let request = server.join().unwrap();
    assert!(
        request.starts_with("POST /v1/chat/completions"),
        "{request}"
    );
    assert!(request
        .to_ascii_lowercase()
        .contains("authorization: bearer secret-key"));
    let body: serde_json::Value =
        serde_json::from_str(&request[request.find('{').unwrap()..]).unwrap();
    assert_eq!(body["model"], "tiny-test-model");
    let messages = body["messages"].as_array().unwrap();
    assert_eq!(messages[0]["role"], "system");
    assert_eq!(
        messages.last().unwrap()["content"],
        "Where can I wash my hands?"
    );
}

#[test]
fn http_errors_and_timeouts_are_reported() {
    let (addr, _server) = serve_once(500, r#"{"error":"model overloaded"}"#, Duration::ZERO);
    let err = client(&addr, Duration::from_secs(5))
        .answer("take a nap")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("HTTP 500") && err.contains("model overloaded"),
        "{err}"
    );

    let (addr, _server) = serve_once(200, r#"{"choices":[]}"#, Duration::ZERO);
    let err = client(&addr, Duration::from_secs(5))
        .answer("take a nap")
        .unwrap_err()
        .to_string();
    assert!(err.contains("no choices[0].message.content"), "{err}");

    let (addr, _server) = serve_once(200, "{}", Duration::from_secs(3));
    let err = client(&addr, Duration::from_millis(500))
        .answer("take a nap")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("request failed") || err.contains("cannot read"),
        "{err}"
    );
}

/// The local LLM (`$LERNR_LLM_DIR`, else models/llm; scripts/fetch-llm.sh): 0 tokens give no text, 1 token a
/// strict prefix of the greedy 32-token answer; the newline stop ends a multi-line answer right after its first
/// line's newline.
#[test]
fn local_llm_stops_at_the_token_cap_and_at_the_first_newline() {
    let file = "SmolLM2-135M-Instruct.Q4_1.gguf";
    let Some(dir) = common::model_dir("LERNR_LLM_DIR", "models/llm", file, "scripts/fetch-llm.sh")
    else {
        return;
    };
    let mut llm = LocalLlm::load(&dir.join(file)).unwrap();
    let prompt = chatml_prompt("Where can I sleep tonight?");
    assert_eq!(llm.complete(&prompt, 0, false).unwrap(), "");
    let one = llm.complete(&prompt, 1, false).unwrap();
    let long = llm.complete(&prompt, 32, false).unwrap();
    eprintln!("1 token: {one:?}; 32 tokens: {long:?}");
    assert!(
        !one.is_empty() && one.len() < long.len() && long.starts_with(&one),
        "{one:?} / {long:?}"
    );

    // Plain text, no chat turn: a list the model goes on with, line after line.
    let prompt = "The rooms of a house:\n1. Kitchen\n2.";
    let free = llm.complete(prompt, 32, false).unwrap();
    let stopped = llm.complete(prompt, 32, true).unwrap();
    eprintln!("free: {free:?}; newline stop: {stopped:?}");
    // The answer has a newline after some text (else this test would check nothing)...
    let lead = free.len() - free.trim_start().len();
    let newline = lead + free.trim_start().find('\n').expect("a multi-line answer");
    assert!(!free[newline..].trim().is_empty(), "{free:?}");
    // ...and the newline stop returns it up to that newline's token: one line, no text after it.
    assert!(
        free.starts_with(&stopped) && stopped.len() > newline && !stopped.trim().contains('\n'),
        "{stopped:?} / {free:?}"
    );
}
