//! The command line: `lernr import | build | query | render | info | convert | sim | classes | go | ask | serve | eval | clip |
//! train-vl`, one file per command. Each command's argument struct resolves its "auto" values once
//! ([`common`]); pipelines live in the library (`lernr::tasks`), and only this layer prints.

mod ask;
mod build;
mod clip;
mod common;
mod eval;
mod go;
mod import;
mod info;
mod locate;
mod query;
mod render;
#[cfg(feature = "serve")]
mod serve;
mod sim;
#[cfg(feature = "train")]
mod train;
#[cfg(feature = "train")]
mod train_locator;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "lernr",
    version,
    about = "Le-RNR-Map in pure Rust: renderable neural radiance maps from RGB-D trajectories"
)]
struct Cli {
    /// More log output (-v info, -vv debug).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Worker threads (default: all cores, or RAYON_NUM_THREADS).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Build a latent map from a lernr-trajectory/1 folder (or a recording read in place with --format), or
    /// add frames to one (--extend).
    Build(build::BuildArgs),
    /// Convert a TUM RGB-D, Replica or ScanNet recording into a lernr-trajectory/1 folder (poses in lernr's
    /// camera axes, world up recorded).
    Import(import::ImportArgs),
    /// Where was this picture taken? The camera's position and heading on the map from the picture and its
    /// depth (RNR latents, rotated cross-correlation), with a confidence and other candidates.
    Locate(locate::LocateArgs),
    /// Find things on a map by words ("couch"; "chair, couch" searches in order) or by a picture.
    Query(query::QueryArgs),
    /// Embed texts or images with the vision-language model (household by default, CLIP with --clip), to debug prompts.
    #[command(subcommand)]
    Clip(clip::ClipCommand),
    /// Render RGB (and depth) of a pose from a map.
    Render(render::RenderArgs),
    /// Describe a map file.
    Info(info::InfoArgs),
    /// Convert a PyTorch RNR-Map checkpoint to safetensors.
    Convert(info::ConvertArgs),
    /// Simulate a furnished apartment and an exploration walk through it: writes a lernr-trajectory/1
    /// folder (RGB, depth, instance ids), scene.json (ground truth) and scene.png (top-down picture).
    Sim(sim::SimArgs),
    /// Show the way to something on the map: a path from the robot (or --from), views rendered along it as
    /// a GIF, the final heading that best shows the query, and its saliency. "chair, couch" chains legs.
    Go(go::GoArgs),
    /// Affordance search: an LLM lists places or objects for a request ("where can I wash my hands?"),
    /// each is matched to the model's vocabulary and searched on the map, most relevant to the request first.
    Ask(ask::AskArgs),
    /// Look at a map in the browser: the floor plan, queries in words or pictures, paths, views from any pose,
    /// affordance questions; and the same as a JSON API.
    #[cfg(feature = "serve")]
    Serve(serve::ServeArgs),
    /// Evaluate object-goal search on simulated apartments like Le-RNR-Map's Table 1: success and
    /// distance-to-success of the map query (with and without negatives) and of baselines.
    Eval(eval::EvalArgs),
    /// Train the household vision-language image tower on simulated train-split scenes (feature `train`).
    #[cfg(feature = "train")]
    TrainVl(train::TrainVlArgs),
    /// Train the learned localizer of `lernr locate` on simulated train-split apartments (feature `train`).
    #[cfg(feature = "train")]
    TrainLocator(train_locator::TrainLocatorArgs),
    /// List the simulator's object classes and how many catalogue models each has per split.
    Classes(sim::ClassesArgs),
}

/// Entry point: runs the command and reports errors with their causes.
pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let level = match cli.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| level.into()),
        )
        .with_writer(std::io::stderr)
        .init();
    // Panics of third-party parsers that lernr turns into errors stay off stderr (the error says what failed).
    lernr::core::panic_guard::install_quiet_hook();
    if let Some(n) = cli.threads {
        if let Err(e) = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
        {
            eprintln!("error: cannot set {n} threads: {e}");
            return std::process::ExitCode::FAILURE;
        }
    }
    match run(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Build(args) => build::run(args),
        Command::Import(args) => import::run(args),
        Command::Locate(args) => locate::run(args),
        Command::Query(args) => query::run(args),
        Command::Clip(cmd) => clip::run_clip(cmd),
        Command::Render(args) => render::run(args),
        Command::Info(args) => info::run(args),
        Command::Convert(args) => info::run_convert(args),
        Command::Sim(args) => sim::run(args),
        Command::Go(args) => go::run(args),
        Command::Ask(args) => ask::run(args),
        #[cfg(feature = "serve")]
        Command::Serve(args) => serve::run(args),
        Command::Eval(args) => eval::run(args),
        #[cfg(feature = "train")]
        Command::TrainVl(args) => train::run(args),
        #[cfg(feature = "train")]
        Command::TrainLocator(args) => train_locator::run(args),
        Command::Classes(args) => sim::run_classes(args),
    }
}
