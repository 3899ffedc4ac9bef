//! `lernr serve`'s JSON API on a real server process: every endpoint with good and bad input (4xx with a message,
//! never a crash), the map file unchanged, 200 concurrent queries from 20 clients, and a full render queue
//! answered with 503 while the server's memory stays bounded. Needs ../shared (RNR weights) and models/minilm;
//! `ask` also needs models/llm (scripts/fetch-llm.sh).

mod common;

use std::time::{Duration, Instant};

use common::viewer::{agent, call, json_call, start_viewer, wait_job};
use serde_json::{json, Value};
use sha2::{Digest, Sha256};

fn sha256(path: &std::path::Path) -> String {
    format!("{:x}", Sha256::digest(std::fs::read(path).unwrap()))
}

fn rss_kb(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// Waits for the job a submission (`202 {"job": id}`) started; its final JSON.
fn run_job(submitted: (u16, Value), a: &ureq::Agent, base: &str, timeout_s: u64) -> Value {
    let (status, sub) = submitted;
    assert_eq!(status, 202, "{sub}");
    wait_job(
        a,
        base,
        sub["job"].as_u64().unwrap(),
        Duration::from_secs(timeout_s),
    )
}

/// Status and body of a request written by hand (headers a client library would not send).
fn raw_request(base: &str, request: &str) -> (u16, String) {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(base.trim_start_matches("http://")).unwrap();
    stream.write_all(request.as_bytes()).unwrap();
    let mut answer = String::new();
    stream.read_to_string(&mut answer).unwrap();
    let status = answer
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    (status, answer)
}

/// Asserts a refusal: `status`, a JSON `error` containing `says`.
fn refused(got: (u16, Value), status: u16, says: &str) {
    let (s, v) = got;
    assert_eq!(s, status, "{v}");
    let msg = v["error"]
        .as_str()
        .unwrap_or_else(|| panic!("no error message in {v}"));
    assert!(
        msg.to_lowercase().contains(&says.to_lowercase()),
        "expected '{says}' in '{msg}'"
    );
}

#[test]
fn every_endpoint_good_and_bad_input_under_load() {
    let Some(server) = start_viewer(&["--queue", "3"]) else {
        return;
    };
    let base = server.url.clone();
    let hash_before = sha256(&server.map);
    let a = agent();
    let url = |p: &str| format!("{base}{p}");

    // ---- the page and the map ----
    let (status, page) = call(&a, "GET", &url("/"), None);
    assert_eq!(status, 200);
    let page = String::from_utf8(page).unwrap();
    assert!(
        page.contains("map-canvas") && page.contains("/app.js"),
        "{page}"
    );
    for asset in ["/app.js", "/style.css"] {
        assert_eq!(call(&a, "GET", &url(asset), None).0, 200, "{asset}");
    }
    let (status, info) = json_call(&a, &url("/api/map"), None);
    assert_eq!(status, 200, "{info}");
    let size = info["size_cells"].as_u64().unwrap() as usize;
    assert_eq!(size, 128);
    assert_eq!(info["frames"], 60);
    assert_eq!(info["vl"]["backend"], "household");
    assert_eq!(info["walk_m_deg"].as_array().unwrap().len(), 60);
    assert_eq!(info["layers"], json!(["colour", "occupancy", "observed"]));
    for layer in ["colour", "occupancy", "observed"] {
        let (status, png) = call(
            &a,
            "GET",
            &url(&format!("/api/map/layers/{layer}.png")),
            None,
        );
        assert_eq!(status, 200);
        let img = image::load_from_memory(&png).unwrap().to_rgba8();
        assert_eq!(img.dimensions(), (size as u32, size as u32));
        let opaque = img.pixels().filter(|p| p[3] == 255).count();
        assert!(opaque > 50, "{layer}: only {opaque} known cells");
    }
    refused(
        json_call(&a, &url("/api/map/layers/nope.png"), None),
        404,
        "no layer",
    );
    refused(json_call(&a, &url("/api/nothing"), None), 404, "no such");

    // ---- queries in words ----
    let q = |body: Value| json_call(&a, &url("/api/query"), Some(&body));
    let (status, found) = q(json!({"text": "bed", "candidates": 3}));
    assert_eq!(status, 200, "{found}");
    let item = &found["items"][0];
    assert_eq!(item["query"], "bed");
    let candidates = item["candidates"].as_array().unwrap();
    assert!(!candidates.is_empty() && candidates.len() <= 3, "{item}");
    let scores = item["scores"].as_array().unwrap();
    assert_eq!(scores.len(), size * size);
    // The best candidate's cell carries the highest score of the heatmap.
    let best = &candidates[0];
    let cell = best["cell"][0].as_u64().unwrap() as usize * size
        + best["cell"][1].as_u64().unwrap() as usize;
    let top = scores
        .iter()
        .filter_map(Value::as_f64)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(
        (scores[cell].as_f64().unwrap() - top).abs() < 1e-3,
        "{best} vs {top}"
    );
    assert!((item["score_range"][1].as_f64().unwrap() - top).abs() < 1e-3);
    // Two items, searched one after the other: the second starts where the first was found.
    let (status, chained) = q(json!({"text": "bed, sofa"}));
    assert_eq!(status, 200, "{chained}");
    assert_eq!(chained["items"].as_array().unwrap().len(), 2);
    assert_eq!(
        chained["items"][1]["from_m"],
        chained["items"][0]["candidates"][0]["position_m"]
    );
    refused(
        q(json!({"text": "bed", "colour": "red"})),
        400,
        "unknown field",
    );
    refused(q(json!({"text": ""})), 400, "empty");
    refused(q(json!({"text": "   "})), 400, "empty");
    refused(q(json!({"text": "a".repeat(10_000)})), 400, "characters");
    refused(q(json!({"text": "bed", "candidates": 0})), 400, "from 1");
    refused(
        q(json!({"text": "bed", "candidates": 1000})),
        400,
        "at most",
    );
    refused(
        q(json!({"text": "bed", "from_m": [500.0, 0.0]})),
        400,
        "outside the map",
    );
    refused(q(json!({"txt": "bed"})), 400, "unknown field");
    refused(q(json!({"text": ", ,,"})), 400, "names nothing");
    refused(
        q(json!({"text": "a, b, c, d, e, f, g, h, i"})),
        400,
        "at most 8",
    );
    // What another site's page could send: a body that is not JSON, a host name that is not this machine.
    let (s, v) = call(
        &a,
        "POST",
        &url("/api/query"),
        Some(("text/plain", br#"{"text": "bed"}"#)),
    );
    refused(
        (s, serde_json::from_slice(&v).unwrap()),
        415,
        "content-type",
    );
    let (s, v) = raw_request(
        &base,
        "GET /api/map HTTP/1.1\r\nHost: evil.example\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(s, 403, "{v}");
    assert!(v.contains("localhost only"), "{v}");
    refused(q(json!(["bed"])), 400, "bad request body");
    let (s, v) = call(
        &a,
        "POST",
        &url("/api/query"),
        Some(("application/json", b"{not json")),
    );
    assert_eq!(s, 400, "{}", String::from_utf8_lossy(&v));
    let (s, _) = call(&a, "POST", &url("/api/query"), None);
    assert_eq!(s, 400);
    refused(
        json_call(&a, &url("/api/query"), None),
        405,
        "another method",
    );
    // An oversized body: 413 in JSON, or (HTTP allows it) the connection closed while the rest is still being
    // sent; either way the server goes on.
    let huge = format!("{{\"text\": \"{}\"}}", "a".repeat(3 << 20));
    match a
        .post(&url("/api/query"))
        .header("Content-Type", "application/json")
        .send(huge.as_bytes())
    {
        Ok(mut resp) => {
            let status = resp.status().as_u16();
            let v: Value = serde_json::from_slice(&resp.body_mut().read_to_vec().unwrap()).unwrap();
            refused((status, v), 413, "length limit");
        }
        Err(e) => eprintln!("oversized body: the server closed the connection early ({e})"),
    }
    assert_eq!(json_call(&a, &url("/api/health"), None).0, 200);

    // ---- a picture as the query ----
    let sim_frame = {
        let img = image::RgbImage::from_fn(64, 64, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 4) as u8, 90])
        });
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    };
    let (s, bytes) = call(
        &a,
        "POST",
        &url("/api/query/image?label=mine&candidates=2"),
        Some(("image/png", &sim_frame)),
    );
    let v: Value = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["items"][0]["query"], "mine");
    assert!(!v["items"][0]["candidates"].as_array().unwrap().is_empty());
    let not_image = |params: &str, body: &[u8]| {
        let (s, bytes) = call(
            &a,
            "POST",
            &url(&format!("/api/query/image{params}")),
            Some(("image/png", body)),
        );
        (s, serde_json::from_slice::<Value>(&bytes).unwrap())
    };
    refused(not_image("", b"this is not a picture"), 400, "not an image");
    refused(not_image("", &sim_frame[..40]), 400, "picture");
    refused(not_image("", b""), 400, "picture");
    refused(not_image("?size=3", &sim_frame), 400, "unknown parameter");
    refused(
        not_image("?candidates=many", &sim_frame),
        400,
        "not a count",
    );

    // ---- paths to a clicked cell ----
    let occupancy = lernr::planning::Occupancy::from_map(
        &lernr::load_map(&server.map).unwrap(),
        lernr::planning::OccupancyConfig::default(),
    );
    let cell_where = |want: lernr::planning::CellState, traversable: bool| {
        (0..size * size)
            .find(|&c| occupancy.state[c] == want && occupancy.traversable[c] == traversable)
            .map(|c| json!([c / size, c % size]))
    };
    let p = |body: Value| json_call(&a, &url("/api/path"), Some(&body));
    let free = cell_where(lernr::planning::CellState::Free, true).unwrap();
    let (status, route) = p(json!({"to_cell": free}));
    assert_eq!(status, 200, "{route}");
    let cells = route["route"]["cells"].as_array().unwrap();
    assert_eq!(cells.last().unwrap(), &free);
    let obstacle = cell_where(lernr::planning::CellState::Obstacle, false).unwrap();
    refused(p(json!({"to_cell": obstacle})), 422, "obstacle");
    refused(p(json!({"to_cell": [0, 0]})), 422, "never observed");
    refused(p(json!({"to_cell": [9999, 3]})), 400, "outside");
    refused(p(json!({"to_cell": [3]})), 400, "bad request body");
    refused(
        p(json!({"to_cell": free, "from_m": [1e9, 0]})),
        400,
        "outside the map",
    );

    // ---- a view from a pose ----
    let start = info["start_m"].clone();
    let (x, z) = (start[0].as_f64().unwrap(), start[1].as_f64().unwrap());
    let r = |body: Value| json_call(&a, &url("/api/render"), Some(&body));
    let job = run_job(
        r(json!({"x_m": x, "z_m": z, "yaw_deg": 30.0})),
        &a,
        &base,
        120,
    );
    assert_eq!(job["state"], "done", "{job}");
    for name in ["rgb.png", "depth.png"] {
        let (s, png) = call(
            &a,
            "GET",
            &url(&format!("/api/jobs/{}/files/{name}", job["id"])),
            None,
        );
        assert_eq!(s, 200);
        let img = image::load_from_memory(&png).unwrap();
        assert_eq!(img.width(), 64, "{name}");
    }
    refused(
        r(json!({"x_m": 100.0, "z_m": 0.0, "yaw_deg": 0.0})),
        400,
        "outside the map",
    );
    refused(r(json!({"x_m": x, "z_m": z})), 400, "missing field");
    refused(
        r(json!({"x_m": x, "z_m": z, "yaw_deg": 0.0, "pitch_deg": 120.0})),
        400,
        "pitch",
    );
    refused(
        r(json!({"x_m": x, "z_m": z, "yaw_deg": 0.0, "res": 5000})),
        400,
        "rays",
    );
    refused(
        r(json!({"x_m": x, "z_m": z, "yaw_deg": 0.0, "roll": 1})),
        400,
        "unknown field",
    );
    refused(json_call(&a, &url("/api/jobs/987654"), None), 404, "no job");
    refused(json_call(&a, &url("/api/jobs/abc"), None), 400, "not a job");
    refused(
        json_call(
            &a,
            &url(&format!("/api/jobs/{}/files/nothing.png", job["id"])),
            None,
        ),
        404,
        "no file",
    );

    // ---- the way to a candidate, and a chained route ----
    let g = |body: Value| json_call(&a, &url("/api/go"), Some(&body));
    let job = run_job(g(json!({"query": "bed", "candidate": 1})), &a, &base, 300);
    assert_eq!(job["state"], "done", "{job}");
    let leg = &job["result"]["legs"][0];
    assert_eq!(leg["goal"]["cell"], best["cell"]);
    let views = leg["views"].as_array().unwrap();
    assert!(!views.is_empty());
    assert_eq!(views.len(), leg["poses_m_deg"].as_array().unwrap().len());
    for name in [
        views[0].as_str().unwrap(),
        leg["saliency"].as_str().unwrap(),
        "topdown.png",
    ] {
        let (s, png) = call(
            &a,
            "GET",
            &url(&format!("/api/jobs/{}/files/{name}", job["id"])),
            None,
        );
        assert_eq!(s, 200, "{name}");
        image::load_from_memory(&png).unwrap();
    }
    // Two items: a chained route, the second leg starting where the first ended.
    let job = run_job(g(json!({"query": "bed, sofa"})), &a, &base, 300);
    assert_eq!(job["state"], "done", "{job}");
    let legs = job["result"]["legs"].as_array().unwrap();
    assert_eq!(legs.len(), 2, "{job}");
    let first_end = legs[0]["path"]["points_m"]
        .as_array()
        .unwrap()
        .last()
        .unwrap()
        .clone();
    let second_start = &legs[1]["path"]["points_m"][0];
    let gap = (first_end[0].as_f64().unwrap() - second_start[0].as_f64().unwrap())
        .hypot(first_end[1].as_f64().unwrap() - second_start[1].as_f64().unwrap());
    assert!(gap < 0.5, "leg 2 starts {gap} m from leg 1's end");
    refused(
        g(json!({"query": "bed, sofa", "candidate": 2})),
        400,
        "single item",
    );
    refused(
        g(json!({"query": "bed", "candidate": 19})),
        400,
        "candidate(s) on the map",
    );
    refused(g(json!({"query": ""})), 400, "empty");
    refused(g(json!({"query": "bed", "speed": 2})), 400, "unknown field");

    // ---- an affordance question (local LLM) ----
    let ask = |body: Value| json_call(&a, &url("/api/ask"), Some(&body));
    refused(ask(json!({"request": ""})), 400, "empty");
    refused(
        ask(json!({"request": "x".repeat(10_000)})),
        400,
        "characters",
    );
    refused(
        ask(json!({"question": "where can I sleep?"})),
        400,
        "unknown field",
    );
    if info["llm_available"] == true {
        let job = run_job(
            ask(json!({"request": "where can I sleep?"})),
            &a,
            &base,
            300,
        );
        assert_eq!(job["state"], "done", "{job}");
        let result = &job["result"];
        assert!(!result["answer"].as_str().unwrap().is_empty(), "{result}");
        assert!(
            !result["targets"].as_array().unwrap().is_empty(),
            "{result}"
        );
    } else {
        assert!(
            std::env::var("CI").is_err(),
            "CI needs models/llm: {}",
            info["llm_problem"]
        );
        refused(ask(json!({"request": "where can I sleep?"})), 503, "LLM");
    }

    // ---- load: 200 queries from 20 clients at once, all answered, all the same answer ----
    let expected = found["items"][0]["candidates"].clone();
    let t0 = Instant::now();
    let clients: Vec<_> = (0..20)
        .map(|_| {
            let base = base.clone();
            std::thread::spawn(move || {
                let a = agent();
                (0..10)
                    .map(|_| {
                        let t = Instant::now();
                        let (s, v) = json_call(
                            &a,
                            &format!("{base}/api/query"),
                            Some(&json!({"text": "bed", "candidates": 3})),
                        );
                        (s, v["items"][0]["candidates"].clone(), t.elapsed())
                    })
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    let mut latencies = Vec::new();
    for c in clients {
        for (s, cands, dt) in c.join().unwrap() {
            assert_eq!(s, 200);
            assert_eq!(cands, expected);
            latencies.push(dt);
        }
    }
    let wall = t0.elapsed();
    latencies.sort();
    assert_eq!(latencies.len(), 200);
    let (median, p99) = (latencies[100], latencies[197]);
    eprintln!(
        "load: 200 queries from 20 clients in {:.2} s: median {:.0} ms, p99 {:.0} ms",
        wall.as_secs_f64(),
        median.as_secs_f64() * 1e3,
        p99.as_secs_f64() * 1e3
    );
    assert!(wall < Duration::from_secs(120), "{wall:?}");

    // A single query on a quiet server, heatmap included (the median of 15).
    let mut quiet: Vec<Duration> = (0..15)
        .map(|_| {
            let t = Instant::now();
            let (s, _) = q(json!({"text": "bed"}));
            assert_eq!(s, 200);
            t.elapsed()
        })
        .collect();
    quiet.sort();
    eprintln!(
        "one query on a quiet server: median {:.1} ms",
        quiet[7].as_secs_f64() * 1e3
    );
    // The issue's bound for a 128 x 128 map on 2 cores (the median, so one slow request does not fail it).
    assert!(quiet[7] < Duration::from_millis(50), "{:?}", quiet[7]);

    // ---- a full render queue: 503 beyond it, memory bounded ----
    let pid = server.child.id();
    let rss_before = rss_kb(pid);
    // 40 renders from 8 clients at once.
    let floods: Vec<_> = (0..8)
        .map(|c| {
            let base = base.clone();
            std::thread::spawn(move || {
                let a = agent();
                (0..5)
                    .map(|k| {
                        let yaw = (c * 5 + k) as f64 * 9.0;
                        json_call(
                            &a,
                            &format!("{base}/api/render"),
                            Some(&json!({"x_m": x, "z_m": z, "yaw_deg": yaw})),
                        )
                    })
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    let answers: Vec<(u16, Value)> = floods.into_iter().flat_map(|f| f.join().unwrap()).collect();
    let (mut accepted, mut turned_away) = (Vec::new(), 0);
    for (k, (s, v)) in answers.into_iter().enumerate() {
        match s {
            202 => accepted.push(v["job"].as_u64().unwrap()),
            503 => {
                assert!(
                    v["error"].as_str().unwrap().contains("queue is full"),
                    "{v}"
                );
                turned_away += 1
            }
            other => panic!("render {k}: {other} {v}"),
        }
    }
    let rss_full = rss_kb(pid);
    // The queue holds 3 and one renders: at most 4 (a few more if renders finished while submitting).
    assert!(
        turned_away >= 30,
        "{turned_away} turned away, {} accepted",
        accepted.len()
    );
    let (_, health) = json_call(&a, &url("/api/health"), None);
    assert!(health["queued"].as_u64().unwrap() <= 3, "{health}");
    for id in accepted {
        assert_eq!(
            wait_job(&a, &base, id, Duration::from_secs(300))["state"],
            "done"
        );
    }
    eprintln!(
        "queue: {turned_away} of 40 renders from 8 clients turned away with 503; RSS {} MB before, {} MB with the queue full, {} MB after",
        rss_before / 1024,
        rss_full / 1024,
        rss_kb(pid) / 1024
    );
    assert!(rss_kb(pid) < rss_before + 400 * 1024, "memory grew");

    // The server is still up, and the map file is untouched.
    assert_eq!(json_call(&a, &url("/api/health"), None).0, 200);
    assert_eq!(sha256(&server.map), hash_before);
}
