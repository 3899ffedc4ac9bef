//! The viewer in a real browser: headless Chromium (Debian's `chromium` and `chromium-driver`, which `.ci/run`
//! installs), driven over WebDriver, opens the page served by `lernr serve` from a test map, types a query and
//! checks the DOM (heatmap drawn, candidates listed), clicks a candidate and waits for the path's frames, and
//! clicks the map for a view. Screenshots go to `target/viewer-screenshots/` (and `$LERNR_SCREENSHOTS_DIR`,
//! which is how `docs/viewer_*.png` are made). Skips without Chromium outside CI; under CI it must run.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine;
use common::viewer::{agent, start_viewer};
use serde_json::{json, Value};

const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

struct Driver {
    child: Child,
    url: String,
    session: String,
    agent: ureq::Agent,
    _profile: tempfile::TempDir,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self
            .agent
            .delete(&format!("{}/session/{}", self.url, self.session))
            .call();
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn webdriver(agent: &ureq::Agent, method: &str, url: &str, body: Option<Value>) -> Value {
    let mut resp = match body {
        Some(b) => agent
            .post(url)
            .header("Content-Type", "application/json")
            .send(b.to_string().as_bytes()),
        None if method == "GET" => agent.get(url).call(),
        None => agent.delete(url).call(),
    }
    .unwrap_or_else(|e| panic!("{method} {url}: {e}"));
    let status = resp.status().as_u16();
    let text = resp
        .body_mut()
        .with_config()
        .limit(64 << 20)
        .read_to_string()
        .unwrap();
    let v: Value = serde_json::from_str(&text).unwrap_or_else(|_| panic!("{url}: {text}"));
    assert_eq!(status, 200, "{method} {url}: {v}");
    v["value"].clone()
}

impl Driver {
    fn start() -> Option<Driver> {
        let (chromium, chromedriver) = (
            Path::new("/usr/bin/chromium"),
            Path::new("/usr/bin/chromedriver"),
        );
        if !chromium.is_file() || !chromedriver.is_file() {
            if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
                panic!("CI needs Debian's chromium and chromium-driver (.ci/run installs them)");
            }
            eprintln!("skipping: /usr/bin/chromium or /usr/bin/chromedriver missing (apt-get install chromium chromium-driver)");
            return None;
        }
        let port = free_port();
        let child = Command::new(chromedriver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start chromedriver");
        let url = format!("http://127.0.0.1:{port}");
        let agent = agent();
        let t0 = Instant::now();
        loop {
            if let Ok(mut r) = agent.get(&format!("{url}/status")).call() {
                let v: Value =
                    serde_json::from_str(&r.body_mut().read_to_string().unwrap()).unwrap();
                if v["value"]["ready"] == true {
                    break;
                }
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "chromedriver did not start"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        let profile = tempfile::tempdir().unwrap();
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": chromium,
                "args": [
                    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                    "--disable-quic", "--no-first-run", "--disable-background-networking",
                    "--disable-component-update", "--disable-sync", "--window-size=1440,900",
                    format!("--user-data-dir={}", profile.path().display()),
                ],
            },
        }}});
        let session = webdriver(&agent, "POST", &format!("{url}/session"), Some(caps));
        let session = session["sessionId"].as_str().unwrap().to_string();
        Some(Driver {
            child,
            url,
            session,
            agent,
            _profile: profile,
        })
    }

    fn cmd(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let url = format!("{}/session/{}{path}", self.url, self.session);
        webdriver(&self.agent, method, &url, body)
    }

    fn script(&self, js: &str) -> Value {
        self.cmd(
            "POST",
            "/execute/sync",
            Some(json!({"script": js, "args": []})),
        )
    }

    fn element(&self, css: &str) -> String {
        let v = self.cmd(
            "POST",
            "/element",
            Some(json!({"using": "css selector", "value": css})),
        );
        v[ELEMENT].as_str().unwrap().to_string()
    }

    fn type_into(&self, css: &str, text: &str) {
        let e = self.element(css);
        self.cmd(
            "POST",
            &format!("/element/{e}/value"),
            Some(json!({"text": text})),
        );
    }

    fn click(&self, css: &str) {
        let e = self.element(css);
        self.cmd("POST", &format!("/element/{e}/click"), Some(json!({})));
    }

    /// Waits until `js` (a function body) returns true.
    fn wait_for(&self, what: &str, js: &str, timeout: Duration) {
        let t0 = Instant::now();
        loop {
            if self.script(js) == Value::Bool(true) {
                return;
            }
            let msg = self.script("return document.getElementById('message').textContent");
            assert!(
                t0.elapsed() < timeout,
                "{what}: not after {timeout:?}; the page says {msg}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn screenshot(&self, name: &str) -> PathBuf {
        let b64 = self.cmd("GET", "/screenshot", None);
        let png = base64::engine::general_purpose::STANDARD
            .decode(b64.as_str().unwrap())
            .unwrap();
        image::load_from_memory(&png).expect("the screenshot is a PNG");
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/viewer-screenshots");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, &png).unwrap();
        if let Some(extra) = std::env::var_os("LERNR_SCREENSHOTS_DIR") {
            std::fs::write(Path::new(&extra).join(name), &png).unwrap();
        }
        path
    }
}

#[test]
fn the_viewer_in_headless_chromium() {
    let Some(server) = start_viewer(&[]) else {
        return;
    };
    let Some(driver) = Driver::start() else {
        return;
    };
    driver.cmd("POST", "/url", Some(json!({"url": server.url})));
    driver.wait_for(
        "the map drawn",
        "return document.getElementById('map-canvas').dataset.ready === 'true'",
        Duration::from_secs(30),
    );
    // The map is drawn: the canvas has coloured pixels.
    let painted = driver.script(
        "const c = document.getElementById('map-canvas'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
         let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n;",
    );
    assert!(painted.as_u64().unwrap() > 1000, "{painted}");

    // An empty query is refused on the page, with a message.
    driver.click("#query-button");
    driver.wait_for(
        "an error message",
        "return document.getElementById('message').className === 'error'",
        Duration::from_secs(10),
    );

    // A query: the heatmap is drawn and the candidates are listed.
    driver.type_into("#query-input", "bed");
    driver.click("#query-button");
    driver.wait_for(
        "candidates listed",
        "return document.getElementById('map-canvas').dataset.heatmap === 'bed' && document.querySelectorAll('#candidates li.candidate').length > 0",
        Duration::from_secs(30),
    );
    let listed = driver.script(
        "return Array.from(document.querySelectorAll('#candidates li.candidate')).map(li => li.textContent)",
    );
    let listed = listed.as_array().unwrap();
    assert!(!listed.is_empty() && listed.len() <= 3, "{listed:?}");
    assert!(listed[0].as_str().unwrap().contains("bed"), "{listed:?}");
    assert!(driver
        .script("return document.getElementById('legend').textContent")
        .as_str()
        .unwrap()
        .contains("heatmap \"bed\""));
    eprintln!(
        "query screenshot: {}",
        driver.screenshot("viewer_query.png").display()
    );

    // A candidate clicked: the path is drawn and its frames play.
    driver.click("#candidates li.candidate");
    driver.wait_for(
        "the path's frames",
        "const p = document.getElementById('path-panel'); const imgs = document.querySelectorAll('#path-frames img');
         return !p.hidden && imgs.length > 0 && Array.from(imgs).every(i => i.complete && i.naturalWidth > 0)
           && document.getElementById('saliency').complete && document.getElementById('saliency').naturalWidth > 0",
        Duration::from_secs(300),
    );
    let frames = driver.script("return document.querySelectorAll('#path-frames img').length");
    eprintln!("path frames: {frames}");
    std::thread::sleep(Duration::from_millis(600));
    eprintln!(
        "path screenshot: {}",
        driver.screenshot("viewer_path.png").display()
    );

    // A click and drag on the map: the view from there.
    driver.script(
        "const c = document.getElementById('map-canvas'); const r = c.getBoundingClientRect();
         const x = r.left + r.width * 0.5, y = r.top + r.height * 0.5;
         c.dispatchEvent(new MouseEvent('mousedown', {clientX: x, clientY: y, bubbles: true}));
         c.dispatchEvent(new MouseEvent('mousemove', {clientX: x + 40, clientY: y, bubbles: true}));
         window.dispatchEvent(new MouseEvent('mouseup', {clientX: x + 40, clientY: y, bubbles: true}));
         return true;",
    );
    driver.wait_for(
        "the view rendered",
        "return document.getElementById('view-panel').dataset.rendered === 'true' && document.getElementById('view-rgb').complete
           && document.getElementById('view-rgb').naturalWidth > 0",
        Duration::from_secs(120),
    );
    let caption = driver.script("return document.getElementById('view-caption').textContent");
    assert!(caption.as_str().unwrap().contains("heading"), "{caption}");
    eprintln!(
        "view screenshot: {}",
        driver.screenshot("viewer_view.png").display()
    );

    // A picture chosen in the drop box: searched, its heatmap drawn under its file name.
    let dir = tempfile::tempdir().unwrap();
    let picture = dir.path().join("probe.png");
    image::RgbImage::from_fn(96, 96, |x, y| {
        image::Rgb([200, (x * 2) as u8, (y * 2) as u8])
    })
    .save(&picture)
    .unwrap();
    let input = driver.element("#picture-input");
    driver.cmd(
        "POST",
        &format!("/element/{input}/value"),
        Some(json!({"text": picture.to_str().unwrap()})),
    );
    driver.wait_for(
        "the picture's candidates",
        "return document.getElementById('map-canvas').dataset.heatmap === 'probe.png' && document.querySelectorAll('#candidates li.candidate').length > 0",
        Duration::from_secs(60),
    );

    // An affordance question: the LLM's answer and the targets searched (where the local LLM is there).
    let (_, info) = common::viewer::json_call(&agent(), &format!("{}/api/map", server.url), None);
    if info["llm_available"] == true {
        driver.type_into("#ask-input", "where can I sleep?");
        driver.click("#ask-button");
        driver.wait_for(
            "the LLM's answer",
            "return !document.getElementById('ask-answer').hidden && document.querySelectorAll('#candidates li.candidate').length > 0",
            Duration::from_secs(300),
        );
        let answer = driver.script("return document.getElementById('ask-answer').textContent");
        assert!(answer.as_str().unwrap().contains("searched"), "{answer}");
        eprintln!(
            "ask screenshot: {}",
            driver.screenshot("viewer_ask.png").display()
        );
    } else {
        assert!(
            std::env::var("CI").is_err(),
            "CI needs models/llm: {}",
            info["llm_problem"]
        );
    }
}
