//! `lernr serve`: the map viewer in the browser, and its JSON API.

use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;

use anyhow::{Context, Result};

use super::common::*;
use lernr::map::load_map;
use lernr::models::RnrModel;
use lernr::query::affordance::OpenAiChat;
use lernr::serve::{LlmSource, ServeConfig, Server, Viewer};

#[derive(Clone, Copy, clap::ValueEnum)]
enum LlmArg {
    Local,
    Openai,
}

#[derive(clap::Args)]
pub(super) struct ServeArgs {
    /// Map file (only read, never written).
    map: PathBuf,
    /// Port to listen on (0: any free port; the address is printed).
    #[arg(long, default_value_t = lernr::serve::DEFAULT_PORT)]
    port: u16,
    /// Address to listen on. Loopback by default: other machines reach the server only when told, e.g.
    /// --bind 0.0.0.0 (the API has no authentication).
    #[arg(long, default_value_t = ServeConfig::default().bind.ip())]
    bind: IpAddr,
    #[command(flatten)]
    clip: ClipArgs,
    /// RNR-Map weights; default: those recorded in the map, then the default search.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Rays per side of the renders.
    #[arg(long, default_value_t = lernr::map::render::DEFAULT_RAYS_RES)]
    res: usize,
    #[command(flatten)]
    orientation: OrientationArgs,
    /// Which LLM answers affordance questions: the local GGUF model, or an OpenAI-compatible server
    /// ($OPENAI_BASE_URL, $OPENAI_MODEL, $OPENAI_API_KEY). Loaded at the first question.
    #[arg(long, value_enum, default_value_t = LlmArg::Local)]
    llm: LlmArg,
    /// Local GGUF model (llama or qwen2 architecture).
    #[arg(long, default_value = lernr::models::llm::DEFAULT_LLM_PATH)]
    llm_model: PathBuf,
    /// Renders, previews and LLM requests that may wait for their turn; more get 503.
    #[arg(long, default_value_t = ServeConfig::default().queue_capacity)]
    queue: usize,
}

pub(super) fn run(args: ServeArgs) -> Result<()> {
    let map = load_map(&args.map)?;
    let vl = match &map.vl {
        Some(_) => Some(vl_for_map(&map, &args.clip)?),
        None => {
            tracing::warn!(
                "{} has no vision-language channels: rendering and paths only",
                args.map.display()
            );
            None
        }
    };
    let model = RnrModel::load(&lernr::map::weights_for_map(&map, args.weights.clone())?)?;
    let llm = match args.llm {
        LlmArg::Local => LlmSource::Local(args.llm_model.clone()),
        LlmArg::Openai => LlmSource::OpenAi(OpenAiChat::from_env()),
    };
    let go_cfg = lernr::tasks::go::GoConfig {
        render_res: args.res,
        ..args.orientation.go_config()
    };
    let viewer = Viewer::new(args.map.clone(), map, vl, model, go_cfg, llm)?;
    let cfg = ServeConfig {
        bind: SocketAddr::new(args.bind, args.port),
        queue_capacity: args.queue,
        ..ServeConfig::default()
    };
    if !args.bind.is_loopback() {
        tracing::warn!(
            "listening on {}: other machines can reach this server, and its API has no authentication",
            args.bind
        );
    }
    let server = Server::bind(viewer, cfg).context("starting the viewer")?;
    // Tests and scripts read this line for the port.
    println!(
        "lernr serve: http://{} (map {}; Ctrl-C stops)",
        server.local_addr(),
        args.map.display()
    );
    use std::io::Write;
    std::io::stdout().flush().ok();
    server.run()?;
    Ok(())
}
