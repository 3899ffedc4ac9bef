//! `lernr serve`: a map in the browser. One page (embedded in the binary, no build step, nothing fetched from
//! elsewhere) over a small JSON API that scripts can use too:
//!
//! | method and path | what |
//! |---|---|
//! | `GET /api/map` | the map: grid, walk, observed area, layers, models |
//! | `GET /api/map/layers/{colour,occupancy,observed}.png` | one pixel per cell (x = row, y = column), transparent where unknown |
//! | `POST /api/query` | words: `{"text": "chair, couch", "candidates": 3}` → candidates and per-cell scores |
//! | `POST /api/query/image?label=L&candidates=K` | a picture (the request body) as the query |
//! | `POST /api/path` | `{"to_cell": [r, q], "from_m": [x, z]}` → the shortest free path to that cell |
//! | `POST /api/render` | `{"x_m", "z_m", "yaw_deg", "pitch_deg"}` → a job: RGB and depth seen from that pose |
//! | `POST /api/go` | `{"query", "candidate"}` → a job: `lernr go`'s path, views along it, final view, saliency |
//! | `POST /api/ask` | `{"request": "where can I wash my hands?"}` → a job: `lernr ask`'s LLM answer and searches |
//! | `GET /api/jobs/{id}` | a job's state, progress and result; `GET /api/jobs/{id}/files/{name}` its pictures |
//! | `GET /api/health` | the queue's load |
//!
//! Errors are JSON `{"error": "..."}` with a 4xx status for bad requests, 503 when the job queue is full, 5xx
//! for failures inside lernr or the LLM (docs/viewer.md lists them). Bound to loopback, requests must name a
//! loopback host, and bodies must be JSON or pictures (no cross-site form posts). The server only reads the map file. Fast work (queries, paths) runs on a bounded
//! pool of blocking threads; renders, previews and LLM requests go through a bounded queue in front of
//! [`ServeConfig::workers`] worker threads. Layer: above the tasks it calls, below the command line.

mod api;
mod jobs;
mod page;
#[cfg(test)]
mod tests;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use crate::core::error::{Error, Result};
use crate::map::LatentMap;
use crate::models::RnrModel;
use crate::planning::Occupancy;
use crate::query::affordance::{AffordanceLlm, OpenAiChat};
use crate::query::QueryConfig;
use crate::tasks::go::GoConfig;
use crate::vl::VisionLanguage;

/// The port `lernr serve` listens on by default.
pub const DEFAULT_PORT: u16 = 8080;

/// Rays per side a render may ask for (`res` of `POST /api/render`, `--res`).
pub const RENDER_RES_RANGE: std::ops::RangeInclusive<usize> = 8..=256;

/// How the server runs.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Address to listen on (loopback by default; port 0 picks a free one, see [`Server::local_addr`]).
    pub bind: SocketAddr,
    /// Threads running renders, previews and LLM requests (each render already uses every core).
    pub workers: usize,
    /// Jobs that may wait for a worker; more are refused with 503.
    pub queue_capacity: usize,
    /// Queries and paths computed at once; more wait for a turn…
    pub query_threads: usize,
    /// …up to this many waiting; more get 503.
    pub query_waiting: usize,
    /// Finished jobs whose results and pictures stay readable.
    pub finished_jobs_kept: usize,
    /// Longest query text, request or label, characters.
    pub max_text_chars: usize,
    /// Most comma-separated items in a query or a route.
    pub max_items: usize,
    /// Largest uploaded picture, bytes.
    pub max_upload_bytes: usize,
    /// Most candidates a query may ask for.
    pub max_candidates: usize,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            bind: SocketAddr::from(([127, 0, 0, 1], DEFAULT_PORT)),
            workers: 1,
            queue_capacity: 8,
            query_threads: 4,
            query_waiting: 64,
            finished_jobs_kept: 32,
            max_text_chars: 500,
            max_items: 8,
            max_upload_bytes: 32 << 20,
            max_candidates: 20,
        }
    }
}

/// Where `POST /api/ask` gets its LLM; loaded at the first request.
#[derive(Debug, Clone)]
pub enum LlmSource {
    /// A local GGUF file ([`crate::models::llm::LocalLlm`]).
    Local(PathBuf),
    /// An OpenAI-compatible chat-completions server.
    OpenAi(OpenAiChat),
}

impl LlmSource {
    fn describe(&self) -> String {
        match self {
            LlmSource::Local(p) => format!("local {}", p.display()),
            LlmSource::OpenAi(c) => format!("{} at {}", c.model, c.base_url),
        }
    }

    /// Whether it can be used at all (the local file exists); a server may still fail later.
    fn available(&self) -> std::result::Result<(), String> {
        match self {
            LlmSource::Local(p) if !p.is_file() => Err(format!(
                "no local LLM at {} (scripts/fetch-llm.sh fetches it, or start lernr serve with --llm openai)",
                p.display()
            )),
            _ => Ok(()),
        }
    }
}

/// What the server shows: one map and the models that answer about it.
pub struct Viewer {
    map_path: PathBuf,
    map: LatentMap,
    vl: Option<Box<dyn VisionLanguage>>,
    model: RnrModel,
    occupancy: Occupancy,
    query_cfg: Option<QueryConfig>,
    go_cfg: GoConfig,
    llm_source: LlmSource,
    llm: Mutex<Option<AffordanceLlm>>,
}

impl Viewer {
    /// A viewer of `map` (read from `map_path`, which is only named, never written) with its RNR `model`, the
    /// vision-language model that built its channels (`None` for maps without them: rendering and paths only),
    /// previews planned as `go_cfg` says, and `ask` answered by `llm`. Queries use the model's own negatives and
    /// score ([`QueryConfig::for_model`]).
    pub fn new(
        map_path: PathBuf,
        map: LatentMap,
        vl: Option<Box<dyn VisionLanguage>>,
        model: RnrModel,
        go_cfg: GoConfig,
        llm: LlmSource,
    ) -> Result<Self> {
        if let (Some(vl), Some(channels)) = (&vl, &map.vl) {
            if vl.identity().dim != channels.dim() {
                return Err(Error::ModelMismatch(format!(
                    "the map's vision-language channels have {} dimensions, the model {}",
                    channels.dim(),
                    vl.identity().dim
                )));
            }
        }
        if !RENDER_RES_RANGE.contains(&go_cfg.render_res) {
            return Err(Error::Config(format!(
                "renders of {} rays a side: lernr serve renders {} to {}",
                go_cfg.render_res,
                RENDER_RES_RANGE.start(),
                RENDER_RES_RANGE.end()
            )));
        }
        let vl = if map.vl.is_some() { vl } else { None };
        let query_cfg = vl
            .as_deref()
            .map(|vl| QueryConfig::for_model(vl, None, None));
        let occupancy = Occupancy::from_map(&map, go_cfg.occupancy);
        Ok(Viewer {
            map_path,
            map,
            vl,
            model,
            occupancy,
            query_cfg,
            go_cfg,
            llm_source: llm,
            llm: Mutex::new(None),
        })
    }
}

/// A bound server: [`Server::local_addr`] tells where, [`Server::run`] serves until Ctrl-C (or
/// [`Server::run_until`] until a future completes).
pub struct Server {
    runtime: tokio::runtime::Runtime,
    listener: tokio::net::TcpListener,
    app: axum::Router,
    addr: SocketAddr,
}

impl Server {
    /// Binds `cfg.bind` and prepares the pages and the API for `viewer`.
    pub fn bind(viewer: Viewer, cfg: ServeConfig) -> Result<Self> {
        if cfg.queue_capacity == 0 || cfg.query_threads == 0 {
            return Err(Error::Config(
                "the job queue and the query pool need room for at least one request".into(),
            ));
        }
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .max_blocking_threads(cfg.query_threads + 2)
            .thread_name("lernr-serve-io")
            .enable_all()
            .build()
            .map_err(|e| Error::Server(format!("cannot start the runtime: {e}")))?;
        let listener = std::net::TcpListener::bind(cfg.bind).map_err(|e| {
            Error::Server(format!(
                "cannot listen on {}: {e} (is another server on that port? --port 0 picks a free one)",
                cfg.bind
            ))
        })?;
        listener
            .set_nonblocking(true)
            .map_err(|e| Error::Server(e.to_string()))?;
        let addr = listener
            .local_addr()
            .map_err(|e| Error::Server(e.to_string()))?;
        let listener = {
            let _guard = runtime.enter();
            tokio::net::TcpListener::from_std(listener).map_err(|e| Error::Server(e.to_string()))?
        };
        let state = api::AppState::new(Arc::new(viewer), cfg, addr.ip().is_loopback());
        let app = api::router(Arc::new(state));
        Ok(Server {
            runtime,
            listener,
            app,
            addr,
        })
    }

    /// Where the server listens.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Serves until Ctrl-C.
    pub fn run(self) -> Result<()> {
        self.run_until(async {
            let _ = tokio::signal::ctrl_c().await;
        })
    }

    /// Serves until `stop` completes, then finishes the requests in flight.
    pub fn run_until(
        self,
        stop: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> Result<()> {
        let Server {
            runtime,
            listener,
            app,
            ..
        } = self;
        runtime.block_on(async move {
            axum::serve(listener, app)
                .with_graceful_shutdown(stop)
                .await
                .map_err(|e| Error::Server(e.to_string()))
        })
    }
}
