//! A running `lernr serve` on a small map for the viewer's tests: a simulated walk over the tiny asset set, built
//! with the household model (dense channels), served on a free loopback port. Killed when dropped.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use super::{lernr, model_dir, shared_dir};

pub struct ViewerServer {
    /// `http://127.0.0.1:PORT`
    pub url: String,
    pub map: PathBuf,
    pub child: Child,
    _dirs: (tempfile::TempDir, tempfile::TempDir),
}

impl Drop for ViewerServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// Builds the test map (or takes `$LERNR_VIEWER_MAP`, a map of the caller's, e.g. for the README's screenshots)
/// and starts `lernr serve` on it with `extra` arguments; `None` (skip) where the RNR weights or MiniLM are
/// missing outside CI.
pub fn start_viewer(extra: &[&str]) -> Option<ViewerServer> {
    let shared = shared_dir()?;
    model_dir(
        "LERNR_MINILM",
        "models/minilm",
        "model.safetensors",
        "scripts/fetch-minilm.sh",
    )?;
    let weights = shared.join("models/rnr/autoenc_large.ckpt");
    let assets = tempfile::tempdir().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    if let Some(map) = std::env::var_os("LERNR_VIEWER_MAP") {
        return Some(serve(PathBuf::from(map), &weights, extra, (assets, tmp)));
    }
    super::tiny_assets::write_tiny_assets(assets.path());
    let sim = tmp.path().join("sim");
    lernr(&[
        "sim",
        "--seed",
        "2",
        "--split",
        "eval",
        "-o",
        &s(&sim),
        "--frames",
        "60",
        "--assets",
        &s(assets.path()),
    ]);
    let map = tmp.path().join("map.safetensors");
    lernr(&[
        "build",
        &s(&sim),
        "-o",
        &s(&map),
        "--weights",
        &s(&weights),
        "--vl-mode",
        "dense",
    ]);
    Some(serve(map, &weights, extra, (assets, tmp)))
}

fn serve(
    map: PathBuf,
    weights: &Path,
    extra: &[&str],
    dirs: (tempfile::TempDir, tempfile::TempDir),
) -> ViewerServer {
    let mut child = Command::new(env!("CARGO_BIN_EXE_lernr"))
        .args(["serve", &s(&map), "--port", "0", "--weights", &s(weights)])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start lernr serve");
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(at) = line.find("http://") {
                let url: String = line[at..].split_whitespace().next().unwrap().to_string();
                let _ = tx.send(url);
            }
        }
    });
    let url = rx
        .recv_timeout(Duration::from_secs(120))
        .expect("lernr serve printed its address");
    ViewerServer {
        url,
        map,
        child,
        _dirs: dirs,
    }
}

/// An HTTP client that hands back every status (4xx and 5xx are answers here, not errors).
pub fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(300)))
        .http_status_as_error(false)
        .build()
        .into()
}

/// `(status, body)` of a request with an optional body.
pub fn call(
    agent: &ureq::Agent,
    method: &str,
    url: &str,
    body: Option<(&str, &[u8])>,
) -> (u16, Vec<u8>) {
    let mut resp = match (method, body) {
        ("GET", _) => agent.get(url).call(),
        (_, Some((ctype, bytes))) => agent.post(url).header("Content-Type", ctype).send(bytes),
        (_, None) => agent.post(url).send_empty(),
    }
    .unwrap_or_else(|e| panic!("{method} {url}: {e}"));
    let status = resp.status().as_u16();
    let bytes = resp
        .body_mut()
        .with_config()
        .limit(64 << 20)
        .read_to_vec()
        .unwrap();
    (status, bytes)
}

/// `(status, JSON)` of a JSON request (or a GET when `body` is `None`).
pub fn json_call(
    agent: &ureq::Agent,
    url: &str,
    body: Option<&serde_json::Value>,
) -> (u16, serde_json::Value) {
    let text = body.map(|b| b.to_string());
    let (status, bytes) = match &text {
        Some(t) => call(agent, "POST", url, Some(("application/json", t.as_bytes()))),
        None => call(agent, "GET", url, None),
    };
    let v = serde_json::from_slice(&bytes)
        .unwrap_or_else(|e| panic!("{url}: not JSON ({e}): {}", String::from_utf8_lossy(&bytes)));
    (status, v)
}

/// Waits for a job to finish; its final JSON.
pub fn wait_job(agent: &ureq::Agent, base: &str, id: u64, timeout: Duration) -> serde_json::Value {
    let t0 = std::time::Instant::now();
    loop {
        let (status, v) = json_call(agent, &format!("{base}/api/jobs/{id}"), None);
        assert_eq!(status, 200, "{v}");
        match v["state"].as_str().unwrap() {
            "done" | "failed" => return v,
            _ => {}
        }
        assert!(
            t0.elapsed() < timeout,
            "job {id} still {v} after {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}
