//! The JSON API's handlers (the table in [`super`]).

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path as UrlPath, Query, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::de::DeserializeOwned;
use serde::Deserialize;
use serde_json::{json, Value};

use super::jobs::{JobOutput, JobWork, Jobs, Progress, SubmitError};
use super::{page, ServeConfig, Viewer, RENDER_RES_RANGE};
use crate::core::error::Error;
use crate::core::geometry::pose::{look_pose, pose_from_row_major, yaw_of};
use crate::core::image::png_bytes;
use crate::planning::CellState;
use crate::query::{QueryConfig, QueryResult, Searcher};
use crate::vl::VisionLanguage;

pub(super) struct AppState {
    viewer: Arc<Viewer>,
    jobs: Jobs,
    cfg: ServeConfig,
    query_gate: Arc<tokio::sync::Semaphore>,
    /// Fast requests holding or waiting for a turn on the pool.
    query_load: Arc<std::sync::atomic::AtomicUsize>,
    /// Bound to loopback: requests must name a loopback host (no DNS rebinding).
    loopback_only: bool,
    info: Value,
    layers: HashMap<&'static str, Vec<u8>>,
}

impl AppState {
    pub(super) fn new(viewer: Arc<Viewer>, cfg: ServeConfig, loopback_only: bool) -> Self {
        let layers = layers(&viewer);
        let info = map_info(&viewer, &cfg, &layers);
        AppState {
            jobs: Jobs::start(cfg.workers, cfg.queue_capacity, cfg.finished_jobs_kept),
            query_gate: Arc::new(tokio::sync::Semaphore::new(cfg.query_threads)),
            query_load: Arc::new(std::sync::atomic::AtomicUsize::new(0)),
            loopback_only,
            viewer,
            cfg,
            info,
            layers,
        }
    }
}

type Shared = State<Arc<AppState>>;

pub(super) fn router(state: Arc<AppState>) -> Router {
    let upload_limit = state.cfg.max_upload_bytes;
    Router::new()
        .route("/", get(|| async { page::html() }))
        .route("/app.js", get(|| async { page::js() }))
        .route("/style.css", get(|| async { page::css() }))
        .route("/api/health", get(health))
        .route("/api/map", get(map))
        .route("/api/map/layers/{name}", get(layer))
        .route("/api/query", post(query_text))
        .route(
            "/api/query/image",
            post(query_image).layer(DefaultBodyLimit::max(upload_limit)),
        )
        .route("/api/path", post(path))
        .route("/api/render", post(render))
        .route("/api/go", post(go))
        .route("/api/ask", post(ask))
        .route("/api/jobs/{id}", get(job))
        .route("/api/jobs/{id}/files/{*name}", get(job_file))
        .fallback(|| async { ApiError::new(StatusCode::NOT_FOUND, "no such page or endpoint") })
        .method_not_allowed_fallback(|| async {
            ApiError::new(
                StatusCode::METHOD_NOT_ALLOWED,
                "this endpoint takes another method (GET for /api/map and jobs, POST for the rest)",
            )
        })
        .layer(axum::middleware::from_fn_with_state(state.clone(), guard))
        .with_state(state)
}

/// Refuses, before any handler runs, what a browser page of another site could send: a request to a server bound
/// to loopback under another host name (DNS rebinding), and a POST body that is not JSON (or, for pictures, an
/// image) — such bodies are the ones other sites may send without the browser asking first.
async fn guard(
    State(state): Shared,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let headers = req.headers();
    if state.loopback_only {
        let host = headers
            .get(header::HOST)
            .and_then(|h| h.to_str().ok())
            .unwrap_or("");
        if !is_loopback_host(host) {
            return ApiError::new(
                StatusCode::FORBIDDEN,
                format!(
                    "this server answers requests for localhost only (Host: '{host}'); start it with --bind to \
                     serve other names"
                ),
            )
            .into_response();
        }
    }
    let has_body = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .map_or(headers.contains_key(header::TRANSFER_ENCODING), |n| {
            n.trim() != "0"
        });
    if req.method() == axum::http::Method::POST && has_body {
        let ctype = headers
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_ascii_lowercase();
        let (ok, wanted) = if req.uri().path() == "/api/query/image" {
            (
                ctype.starts_with("image/") || ctype.starts_with("application/octet-stream"),
                "image/… or application/octet-stream",
            )
        } else {
            (ctype.starts_with("application/json"), "application/json")
        };
        if !ok {
            return ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                format!("the body's Content-Type is '{ctype}'; this endpoint reads {wanted}"),
            )
            .into_response();
        }
    }
    next.run(req).await
}

/// Whether a Host header names this machine: `localhost` or a loopback address, with or without a port.
pub(super) fn is_loopback_host(host: &str) -> bool {
    let name = match host.strip_prefix('[') {
        Some(rest) => rest.split(']').next().unwrap_or(""),
        None => host.split(':').next().unwrap_or(""),
    };
    name.eq_ignore_ascii_case("localhost")
        || name
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// An error answer: `{"error": message}` with its status.
#[derive(Debug)]
pub(super) struct ApiError {
    status: StatusCode,
    message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        ApiError {
            status,
            message: message.into(),
        }
    }
    fn bad(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message)
    }
}

impl From<Error> for ApiError {
    fn from(e: Error) -> Self {
        ApiError::new(status_of(&e), e.to_string())
    }
}

/// The HTTP status of a library error: the request's fault (4xx) or lernr's (5xx).
fn status_of(e: &Error) -> StatusCode {
    match e {
        Error::Context { source, .. } => status_of(source),
        Error::Input(_) | Error::Pose(_) | Error::Config(_) | Error::Image { .. } => {
            StatusCode::BAD_REQUEST
        }
        Error::Unreachable(_) | Error::MapHasNoFrames => StatusCode::UNPROCESSABLE_ENTITY,
        Error::NoVlChannels | Error::ModelMismatch(_) => StatusCode::CONFLICT,
        Error::Llm(_) => StatusCode::BAD_GATEWAY,
        _ => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if self.status == StatusCode::INTERNAL_SERVER_ERROR {
            tracing::warn!("{}: {}", self.status, self.message);
        }
        (self.status, Json(json!({ "error": self.message }))).into_response()
    }
}

type ApiResult<T> = Result<T, ApiError>;

/// A request body as it arrived, or why it could not be read (too large: 413), as a JSON error.
type BodyBytes = Result<Bytes, axum::extract::rejection::BytesRejection>;

fn read_body(bytes: BodyBytes) -> ApiResult<Bytes> {
    bytes.map_err(|e| ApiError::new(e.status(), e.body_text()))
}

/// A JSON body as `T`, unknown fields refused (each request type says `deny_unknown_fields`).
fn body<T: DeserializeOwned>(bytes: BodyBytes) -> ApiResult<T> {
    let bytes = read_body(bytes)?;
    if bytes.is_empty() {
        return Err(ApiError::bad("the request needs a JSON body"));
    }
    serde_json::from_slice(&bytes).map_err(|e| ApiError::bad(format!("bad request body: {e}")))
}

fn check_text(cfg: &ServeConfig, what: &str, text: &str) -> ApiResult<()> {
    if text.trim().is_empty() {
        return Err(ApiError::bad(format!("the {what} is empty")));
    }
    let n = text.chars().count();
    if n > cfg.max_text_chars {
        return Err(ApiError::bad(format!(
            "the {what} has {n} characters; at most {} are read",
            cfg.max_text_chars
        )));
    }
    Ok(())
}

/// The comma-separated items of a query, at least one and at most `max_items`.
fn check_items(cfg: &ServeConfig, text: &str) -> ApiResult<Vec<String>> {
    let items = crate::core::text::split_list(text);
    if items.is_empty() {
        return Err(ApiError::bad(format!(
            "\"{text}\" names nothing to look for"
        )));
    }
    if items.len() > cfg.max_items {
        return Err(ApiError::bad(format!(
            "\"{text}\" has {} items; at most {} are searched in one request",
            items.len(),
            cfg.max_items
        )));
    }
    Ok(items)
}

fn check_candidates(cfg: &ServeConfig, k: Option<usize>) -> ApiResult<usize> {
    match k.unwrap_or(1) {
        0 => Err(ApiError::bad("candidates are counted from 1")),
        k if k > cfg.max_candidates => Err(ApiError::bad(format!(
            "at most {} candidates are reported, not {k}",
            cfg.max_candidates
        ))),
        k => Ok(k),
    }
}

/// A map-frame position given by a client, checked to lie on the grid.
fn check_position(viewer: &Viewer, what: &str, (x, z): (f64, f64)) -> ApiResult<(f64, f64)> {
    let grid = &viewer.map.grid;
    if !(x.is_finite() && z.is_finite()) || grid.cell_of(x as f32, z as f32).is_none() {
        return Err(ApiError::bad(format!(
            "{what} ({x}, {z}) m is outside the map, which spans ±{} m in x and z",
            grid.half_extent_m()
        )));
    }
    Ok((x, z))
}

fn start_of(viewer: &Viewer, from_m: Option<[f64; 2]>) -> ApiResult<(f64, f64)> {
    match from_m {
        Some([x, z]) => check_position(viewer, "the start", (x, z)),
        None => Ok(crate::planning::start_position_m(&viewer.map, None)?),
    }
}

fn vl_of(viewer: &Viewer) -> ApiResult<(&dyn VisionLanguage, &QueryConfig)> {
    match (viewer.vl.as_deref(), viewer.query_cfg.as_ref()) {
        (Some(vl), Some(cfg)) => Ok((vl, cfg)),
        _ => Err(ApiError::from(Error::NoVlChannels)),
    }
}

/// Runs fast work (a query, a path) on the blocking pool, at most `query_threads` at once and `query_waiting`
/// more waiting (503 beyond); the turn is held until the work ends, even when the client has gone.
async fn blocking<T: Send + 'static>(
    state: &AppState,
    work: impl FnOnce() -> ApiResult<T> + Send + 'static,
) -> ApiResult<T> {
    use std::sync::atomic::Ordering;
    struct Load(Arc<std::sync::atomic::AtomicUsize>);
    impl Drop for Load {
        fn drop(&mut self) {
            self.0.fetch_sub(1, Ordering::SeqCst);
        }
    }
    let load = Load(state.query_load.clone());
    if load.0.fetch_add(1, Ordering::SeqCst) >= state.cfg.query_threads + state.cfg.query_waiting {
        return Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "too many queries at once: try again shortly",
        ));
    }
    let permit = state
        .query_gate
        .clone()
        .acquire_owned()
        .await
        .map_err(|_| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "the server is stopping"))?;
    tokio::task::spawn_blocking(move || {
        let (_permit, _load) = (permit, load);
        work()
    })
    .await
    .map_err(|_| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal error"))?
}

fn submit(state: &AppState, kind: &'static str, work: JobWork) -> ApiResult<Response> {
    match state.jobs.submit(kind, work) {
        Ok(id) => Ok((
            StatusCode::ACCEPTED,
            Json(json!({ "job": id, "status": format!("/api/jobs/{id}") })),
        )
            .into_response()),
        Err(SubmitError::Full { capacity }) => Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            format!(
                "the job queue is full ({capacity} waiting): try again when a render has finished"
            ),
        )),
        Err(SubmitError::Stopped) => Err(ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "the server's workers have stopped",
        )),
    }
}

// ---- map ----

async fn health(State(state): Shared) -> Json<Value> {
    let (queued, running, capacity) = state.jobs.load();
    Json(json!({ "ok": true, "queued": queued, "running": running, "queue_capacity": capacity }))
}

async fn map(State(state): Shared) -> Json<Value> {
    Json(state.info.clone())
}

async fn layer(State(state): Shared, UrlPath(name): UrlPath<String>) -> ApiResult<Response> {
    let key = name.strip_suffix(".png").unwrap_or(&name);
    let png = state.layers.get(key).ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            format!(
                "no layer '{name}'; this map has {}",
                state.layers.keys().copied().collect::<Vec<_>>().join(", ")
            ),
        )
    })?;
    Ok(png_response(png.clone()))
}

fn png_response(bytes: Vec<u8>) -> Response {
    ([(header::CONTENT_TYPE, "image/png")], bytes).into_response()
}

/// The colour of the cells that hold RNR codes in the `observed` layer (the page's legend says the same).
const OBSERVED_RGBA: [u8; 4] = [120, 170, 220, 255];

/// The map's layers as PNG, one pixel per cell (x = row, y = column), transparent where nothing is known.
fn layers(viewer: &Viewer) -> HashMap<&'static str, Vec<u8>> {
    let s = viewer.map.grid.size_cells as u32;
    let occ = &viewer.occupancy;
    let mut out = HashMap::new();
    let occupancy = image::RgbaImage::from_fn(s, s, |x, y| {
        let c = x as usize * s as usize + y as usize;
        image::Rgba(match (occ.state[c], occ.near_obstacle[c]) {
            (CellState::Free, false) => [235, 235, 225, 255],
            (CellState::Free, true) => [205, 205, 195, 255],
            (CellState::Obstacle, _) => [60, 60, 70, 255],
            (CellState::Unknown, _) => [0, 0, 0, 0],
        })
    });
    out.insert("occupancy", png_bytes(&occupancy));
    let rnr_count = &viewer.map.rnr_count;
    let observed = image::RgbaImage::from_fn(s, s, |x, y| {
        if rnr_count[x as usize * s as usize + y as usize] > 0 {
            image::Rgba(OBSERVED_RGBA)
        } else {
            image::Rgba([0, 0, 0, 0])
        }
    });
    out.insert("observed", png_bytes(&observed));
    if let Some(colours) = &viewer.map.colours {
        let colour = image::RgbaImage::from_fn(s, s, |x, y| {
            let c = x as usize * s as usize + y as usize;
            match colours.rgb8(c) {
                Some([r, g, b]) => image::Rgba([r, g, b, 255]),
                None => image::Rgba([0, 0, 0, 0]),
            }
        });
        out.insert("colour", png_bytes(&colour));
    }
    out
}

fn map_info(viewer: &Viewer, cfg: &ServeConfig, layers: &HashMap<&'static str, Vec<u8>>) -> Value {
    let map = &viewer.map;
    let s = map.grid.size_cells;
    let known: Vec<usize> = (0..s * s)
        .filter(|&c| map.rnr_count[c] > 0 || viewer.occupancy.state[c] != CellState::Unknown)
        .collect();
    let bbox = if known.is_empty() {
        [0, s - 1, 0, s - 1]
    } else {
        let rows = known.iter().map(|c| c / s);
        let cols = known.iter().map(|c| c % s);
        [
            rows.clone().min().unwrap_or(0),
            rows.max().unwrap_or(s - 1),
            cols.clone().min().unwrap_or(0),
            cols.max().unwrap_or(s - 1),
        ]
    };
    let walk: Vec<[f64; 3]> = map
        .frame_poses
        .iter()
        .map(|p| [p[(0, 3)], p[(2, 3)], yaw_of(p).to_degrees()])
        .collect();
    let layer_names: Vec<&str> = ["colour", "occupancy", "observed"]
        .into_iter()
        .filter(|n| layers.contains_key(n))
        .collect();
    json!({
        "map": viewer.map_path,
        "size_cells": s,
        "cell_size_m": map.grid.cell_size_m,
        "half_extent_m": map.grid.half_extent_m(),
        "frames": map.frame_poses.len(),
        "observed_cells": map.observed_cells(),
        "known_bbox_cells": bbox,
        "layers": layer_names,
        "walk_m_deg": walk,
        "start_m": crate::planning::start_position_m(map, None).ok(),
        "vl": map.vl.as_ref().map(|v| json!({
            "backend": v.identity.backend,
            "weights": v.identity.weights,
            "mode": v.mode,
            "dim": v.dim(),
        })),
        "queries": viewer.vl.is_some(),
        "negatives": viewer.query_cfg.as_ref().map(|c| c.negatives.clone()),
        "rnr_weights": viewer.model.weights.path,
        "render_res": viewer.go_cfg.render_res,
        "far_m": viewer.model.config.far_m,
        "llm": viewer.llm_source.describe(),
        "llm_available": viewer.llm_source.available().is_ok(),
        "llm_problem": viewer.llm_source.available().err(),
        "limits": {
            "max_text_chars": cfg.max_text_chars,
            "max_items": cfg.max_items,
            "render_res": [RENDER_RES_RANGE.start(), RENDER_RES_RANGE.end()],
            "max_candidates": cfg.max_candidates,
            "max_upload_bytes": cfg.max_upload_bytes,
            "queue_capacity": cfg.queue_capacity,
        },
    })
}

// ---- queries ----

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct QueryRequest {
    /// Words; commas separate items searched one after another.
    text: String,
    candidates: Option<usize>,
    /// Where the search starts (default: the robot's last pose), map frame metres.
    from_m: Option<[f64; 2]>,
}

/// One item's answer: its candidates and every cell's score (`null` where unobserved).
fn item_json(viewer: &Viewer, r: &QueryResult) -> Value {
    let count = viewer.map.vl.as_ref().map(|v| &v.count);
    let observed = |c: usize| count.is_some_and(|n| n[c] > 0);
    let mut range = (f32::INFINITY, f32::NEG_INFINITY);
    let scores: Vec<Value> = r
        .scores
        .iter()
        .enumerate()
        .map(|(c, &v)| {
            if observed(c) && v.is_finite() {
                range = (range.0.min(v), range.1.max(v));
                // 4 decimals are plenty for a heatmap and keep the answer small.
                json!((v as f64 * 1e4).round() / 1e4)
            } else {
                Value::Null
            }
        })
        .collect();
    json!({
        "query": r.query,
        "from_m": r.from_m,
        "candidates": r.candidates,
        "scores": scores,
        "score_range": if range.0 <= range.1 { json!([range.0, range.1]) } else { Value::Null },
    })
}

async fn query_text(State(state): Shared, bytes: BodyBytes) -> ApiResult<Json<Value>> {
    let req: QueryRequest = body(bytes)?;
    check_text(&state.cfg, "query", &req.text)?;
    check_items(&state.cfg, &req.text)?;
    let k = check_candidates(&state.cfg, req.candidates)?;
    let viewer = state.viewer.clone();
    vl_of(&viewer)?;
    let start = start_of(&viewer, req.from_m)?;
    blocking(&state.clone(), move || {
        let t0 = Instant::now();
        let (vl, cfg) = vl_of(&viewer)?;
        let searcher = Searcher::new(
            vl,
            QueryConfig {
                max_candidates: k,
                ..cfg.clone()
            },
        )?;
        let results = searcher.search_sequence(&viewer.map, &req.text, start)?;
        let items: Vec<Value> = results.iter().map(|r| item_json(&viewer, r)).collect();
        Ok(Json(
            json!({ "items": items, "seconds": t0.elapsed().as_secs_f64() }),
        ))
    })
    .await
}

async fn query_image(
    State(state): Shared,
    params: Result<Query<HashMap<String, String>>, axum::extract::rejection::QueryRejection>,
    bytes: BodyBytes,
) -> ApiResult<Json<Value>> {
    let Query(params) = params.map_err(|e| ApiError::bad(e.body_text()))?;
    if let Some(unknown) = params
        .keys()
        .find(|k| !matches!(k.as_str(), "label" | "candidates"))
    {
        return Err(ApiError::bad(format!(
            "unknown parameter '{unknown}' (label, candidates)"
        )));
    }
    let label = params
        .get("label")
        .cloned()
        .unwrap_or_else(|| "the picture".into());
    check_text(&state.cfg, "label", &label)?;
    let k = match params.get("candidates") {
        Some(v) => Some(
            v.parse::<usize>()
                .map_err(|_| ApiError::bad(format!("candidates '{v}' is not a count")))?,
        ),
        None => None,
    };
    let k = check_candidates(&state.cfg, k)?;
    let bytes = read_body(bytes)?;
    if bytes.is_empty() {
        return Err(ApiError::bad(
            "the request body should be the picture (PNG or JPEG bytes)",
        ));
    }
    let viewer = state.viewer.clone();
    vl_of(&viewer)?;
    let start = start_of(&viewer, None)?;
    blocking(&state.clone(), move || {
        let t0 = Instant::now();
        let picture = crate::core::image::decode_image(&bytes)
            .map_err(|m| ApiError::bad(format!("the uploaded picture: {m}")))?
            .to_rgb8();
        let (vl, cfg) = vl_of(&viewer)?;
        let searcher = Searcher::new(
            vl,
            QueryConfig {
                max_candidates: k,
                ..cfg.clone()
            },
        )?;
        let r = searcher.search_image(&viewer.map, &label, &picture, start)?;
        Ok(Json(
            json!({ "items": [item_json(&viewer, &r)], "seconds": t0.elapsed().as_secs_f64() }),
        ))
    })
    .await
}

// ---- paths ----

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PathRequest {
    /// The goal cell `[row, column]`.
    to_cell: [usize; 2],
    from_m: Option<[f64; 2]>,
}

async fn path(State(state): Shared, bytes: BodyBytes) -> ApiResult<Json<Value>> {
    let req: PathRequest = body(bytes)?;
    let viewer = state.viewer.clone();
    let s = viewer.map.grid.size_cells;
    if req.to_cell[0] >= s || req.to_cell[1] >= s {
        return Err(ApiError::bad(format!(
            "cell {:?} is outside the {s} x {s} grid",
            req.to_cell
        )));
    }
    let start = start_of(&viewer, req.from_m)?;
    blocking(&state.clone(), move || {
        let route = crate::planning::route_to_cell(
            &viewer.map,
            &viewer.occupancy,
            start,
            (req.to_cell[0], req.to_cell[1]),
        )?;
        Ok(Json(json!({ "from_m": start, "route": route })))
    })
    .await
}

// ---- jobs: render, go, ask ----

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RenderRequest {
    x_m: f64,
    z_m: f64,
    /// Heading about +y, degrees: 0 looks along −z, 90 along −x.
    yaw_deg: f64,
    /// Positive looks up, degrees.
    pitch_deg: Option<f64>,
    /// Rays per side (default the server's).
    res: Option<usize>,
}

async fn render(State(state): Shared, bytes: BodyBytes) -> ApiResult<Response> {
    let req: RenderRequest = body(bytes)?;
    let viewer = state.viewer.clone();
    let (x, z) = check_position(&viewer, "the camera", (req.x_m, req.z_m))?;
    let pitch_deg = req.pitch_deg.unwrap_or(0.0);
    if !req.yaw_deg.is_finite() || !(-89.0..=89.0).contains(&pitch_deg) {
        return Err(ApiError::bad(
            "yaw_deg must be a number and pitch_deg within ±89°",
        ));
    }
    let res = req.res.unwrap_or(viewer.go_cfg.render_res);
    if !RENDER_RES_RANGE.contains(&res) {
        return Err(ApiError::bad(format!(
            "res {res}: renders have {} to {} rays a side",
            RENDER_RES_RANGE.start(),
            RENDER_RES_RANGE.end()
        )));
    }
    let yaw_deg = req.yaw_deg;
    submit(
        &state,
        "render",
        Box::new(move |progress: &Progress| {
            progress.set(0, 1, "rendering the view");
            let t0 = Instant::now();
            let camera_to_map = look_pose(x, 0.0, z, yaw_deg.to_radians(), pitch_deg.to_radians());
            let view =
                crate::map::render::render_view(&viewer.model, &viewer.map, &camera_to_map, res)
                    .map_err(|e| e.to_string())?;
            let seconds = t0.elapsed().as_secs_f64();
            let far = viewer.model.config.far_m as f32;
            let rgb = crate::core::image::rgb_to_image(&view.rgb, view.rgb_res, view.rgb_res);
            let depth =
                crate::core::image::depth_preview(&view.depth_m, view.rays_res, view.rays_res, far);
            let (lo, hi) = view
                .depth_m
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &d| {
                    (a.min(d), b.max(d))
                });
            progress.set(1, 1, "rendered");
            let observed = viewer
                .map
                .grid
                .cell_of(x as f32, z as f32)
                .is_some_and(|(r, q)| viewer.map.rnr_count[r * viewer.map.grid.size_cells + q] > 0);
            Ok(JobOutput {
                result: json!({
                    "x_m": x, "z_m": z, "yaw_deg": yaw_deg, "pitch_deg": pitch_deg,
                    "rgb_res": view.rgb_res, "rays_res": view.rays_res,
                    "depth_range_m": [lo, hi], "far_m": far,
                    "render_s": seconds,
                    "camera_cell_observed": observed,
                    "rgb": "rgb.png", "depth": "depth.png",
                }),
                files: vec![
                    ("rgb.png".into(), png_bytes(&rgb)),
                    ("depth.png".into(), png_bytes(&depth)),
                ],
            })
        }),
    )
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GoRequest {
    /// Words; commas separate items visited one after another.
    query: String,
    /// Go to this candidate (1-based) of a single item instead of the best.
    candidate: Option<usize>,
    from_m: Option<[f64; 2]>,
}

async fn go(State(state): Shared, bytes: BodyBytes) -> ApiResult<Response> {
    let req: GoRequest = body(bytes)?;
    check_text(&state.cfg, "query", &req.query)?;
    let viewer = state.viewer.clone();
    vl_of(&viewer)?;
    let items = check_items(&state.cfg, &req.query)?;
    if let Some(k) = req.candidate {
        check_candidates(&state.cfg, Some(k))?;
        if items.len() > 1 {
            return Err(ApiError::bad(format!(
                "a candidate applies to a single item; \"{}\" has {}",
                req.query,
                items.len()
            )));
        }
    }
    let start = start_of(&viewer, req.from_m)?;
    if let Some(k) = req.candidate {
        // Refuse a candidate the map does not have now, not after the job has queued.
        let (viewer, item) = (viewer.clone(), items[0].clone());
        blocking(&state.clone(), move || {
            let (vl, cfg) = vl_of(&viewer)?;
            let searcher = Searcher::new(
                vl,
                QueryConfig {
                    max_candidates: k,
                    ..cfg.clone()
                },
            )?;
            let found = searcher
                .search_text(&viewer.map, &item, start)?
                .candidates
                .len();
            if found < k {
                return Err(ApiError::bad(format!(
                    "\"{item}\" has {found} candidate(s) on the map, not {k}"
                )));
            }
            Ok(())
        })
        .await?;
    }
    submit(
        &state,
        "go",
        Box::new(move |progress: &Progress| {
            go_job(&viewer, &req, start, progress).map_err(|e| e.to_string())
        }),
    )
}

fn go_job(
    viewer: &Viewer,
    req: &GoRequest,
    start: (f64, f64),
    progress: &Progress,
) -> crate::Result<JobOutput> {
    let vl = viewer.vl.as_deref().ok_or(Error::NoVlChannels)?;
    let query_cfg = viewer.query_cfg.clone().ok_or(Error::NoVlChannels)?;
    let t0 = Instant::now();
    let legs_total = req
        .candidate
        .map_or_else(|| crate::core::text::split_list(&req.query).len(), |_| 1);
    progress.set(0, legs_total, "planning and rendering the path");
    let report = |p: &crate::tasks::go::GoProgress| {
        progress.set(
            p.done,
            p.total,
            &format!("leg {}/{}: {}", p.leg, p.legs, p.stage),
        )
    };
    let plan = match req.candidate {
        Some(k) => crate::tasks::go::go_to_candidate(
            &viewer.model,
            &viewer.map,
            vl,
            &req.query,
            start,
            k,
            &query_cfg,
            &viewer.go_cfg,
            &report,
        )?,
        None => crate::tasks::go::go(
            &viewer.model,
            &viewer.map,
            vl,
            &req.query,
            start,
            1,
            &query_cfg,
            &viewer.go_cfg,
            &report,
        )?,
    };
    let mut files = vec![("topdown.png".to_string(), png_bytes(&plan.topdown()))];
    let mut legs = Vec::new();
    for (i, (goal, leg)) in plan.legs.iter().enumerate() {
        let views = plan.leg_views(i);
        let mut view_files = Vec::new();
        for (k, img) in views.iter().enumerate() {
            let name = format!("leg-{}/view-{k:03}.png", i + 1);
            files.push((name.clone(), png_bytes(img)));
            view_files.push(name);
        }
        let saliency = format!("leg-{}/saliency.png", i + 1);
        files.push((
            saliency.clone(),
            png_bytes(&plan.leg_saliency_picture(i, 256)),
        ));
        let poses: Vec<[f64; 4]> = leg
            .poses_map
            .iter()
            .filter_map(|p| pose_from_row_major(p).ok())
            .map(|p| {
                let forward_y = -p[(1, 2)];
                [
                    p[(0, 3)],
                    p[(2, 3)],
                    yaw_of(&p).to_degrees(),
                    forward_y.clamp(-1.0, 1.0).asin().to_degrees(),
                ]
            })
            .collect();
        legs.push(json!({
            "query": leg.query,
            "goal": goal,
            "path": leg.path,
            "object": leg.object,
            "poses_m_deg": poses,
            "heading_yaw_deg": leg.heading.yaw_rad.to_degrees(),
            "heading_pitch_deg": leg.heading.pitch_rad.to_degrees(),
            "heading_score": leg.heading.score,
            "views": view_files,
            "saliency": saliency,
            "timings_s": leg.timings,
        }));
    }
    Ok(JobOutput {
        result: json!({
            "query": req.query,
            "items": plan.items,
            "start_m": plan.start_m,
            "legs": legs,
            "topdown": "topdown.png",
            "seconds": t0.elapsed().as_secs_f64(),
        }),
        files,
    })
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AskRequest {
    request: String,
}

async fn ask(State(state): Shared, bytes: BodyBytes) -> ApiResult<Response> {
    let req: AskRequest = body(bytes)?;
    check_text(&state.cfg, "request", &req.request)?;
    let viewer = state.viewer.clone();
    vl_of(&viewer)?;
    viewer
        .llm_source
        .available()
        .map_err(|m| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, m))?;
    start_of(&viewer, None)?;
    submit(
        &state,
        "ask",
        Box::new(move |progress: &Progress| {
            ask_job(&viewer, &req.request, progress).map_err(|e| e.to_string())
        }),
    )
}

fn ask_job(viewer: &Viewer, request: &str, progress: &Progress) -> crate::Result<JobOutput> {
    use crate::query::affordance::AffordanceLlm;
    let vl = viewer.vl.as_deref().ok_or(Error::NoVlChannels)?;
    let mut slot = viewer.llm.lock().unwrap_or_else(|e| e.into_inner());
    if slot.is_none() {
        progress.set(0, 3, "loading the LLM");
        *slot = Some(match &viewer.llm_source {
            super::LlmSource::Local(path) => {
                AffordanceLlm::Local(Box::new(crate::models::llm::LocalLlm::load(path)?))
            }
            super::LlmSource::OpenAi(chat) => AffordanceLlm::OpenAi(chat.clone()),
        });
    }
    let llm = slot.as_mut().expect("loaded above");
    progress.set(1, 3, "asking the LLM");
    let cfg = crate::tasks::ask::AskConfig::for_model(vl);
    let outcome = crate::tasks::ask::ask(&viewer.map, vl, llm, request, &cfg, &|_, _| {
        progress.set(2, 3, "searching the map for the answer's targets")
    })?;
    let targets: Vec<Value> = outcome
        .targets
        .iter()
        .map(|t| {
            json!({
                "item": t.item,
                "matched": t.matched,
                "searched": t.searched,
                "relevance": t.relevance,
                "result": item_json(viewer, &t.result),
            })
        })
        .collect();
    Ok(JobOutput {
        result: json!({
            "request": outcome.request,
            "answer": outcome.answer.trim(),
            "llm_seconds": outcome.llm_seconds,
            "first_found": outcome.first_found().map(|t| t.searched.clone()),
            "targets": targets,
        }),
        files: Vec::new(),
    })
}

async fn job(State(state): Shared, UrlPath(id): UrlPath<String>) -> ApiResult<Json<Value>> {
    let id = parse_job_id(&id)?;
    let view = state.jobs.view(id).ok_or_else(|| unknown_job(id))?;
    Ok(Json(serde_json::to_value(view).map_err(|e| {
        ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string())
    })?))
}

async fn job_file(
    State(state): Shared,
    UrlPath((id, name)): UrlPath<(String, String)>,
) -> ApiResult<Response> {
    let id = parse_job_id(&id)?;
    state.jobs.view(id).ok_or_else(|| unknown_job(id))?;
    let bytes = state.jobs.file(id, &name).ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            format!("job {id} has no file '{name}' (yet)"),
        )
    })?;
    Ok(png_response(bytes))
}

fn parse_job_id(id: &str) -> ApiResult<u64> {
    id.parse()
        .map_err(|_| ApiError::bad(format!("'{id}' is not a job number")))
}

fn unknown_job(id: u64) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        format!("no job {id} (unknown, or finished long enough ago to be forgotten)"),
    )
}
