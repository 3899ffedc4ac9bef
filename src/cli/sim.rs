//! `lernr sim` (a simulated apartment walk) and `lernr classes` (the simulator's object classes).

use std::path::{Path, PathBuf};

use anyhow::Result;

use super::common::*;

#[derive(clap::Args)]
pub(super) struct SimArgs {
    /// Layout and walk seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Seed of the walk alone (default: --seed): another walk through the same apartment.
    #[arg(long)]
    walk_seed: Option<u64>,
    /// Furniture models to use: train, or the held-out eval models.
    #[arg(long, default_value = "train")]
    split: lernr::sim::classes::Split,
    /// Output folder.
    #[arg(short, long)]
    output: PathBuf,
    /// Number of frames of the walk.
    #[arg(long, default_value_t = lernr::sim::walk::WalkConfig::default().frames)]
    frames: usize,
    /// Image side in pixels of square frames (90° field of view unless --hfov).
    #[arg(long, default_value_t = lernr::sim::scene::SimConfig::default().width_px, conflicts_with_all = ["width", "height"])]
    size: u32,
    /// Image width in pixels (with --height: frames that are not square).
    #[arg(long, requires = "height")]
    width: Option<u32>,
    /// Image height in pixels.
    #[arg(long, requires = "width")]
    height: Option<u32>,
    /// Horizontal field of view, degrees.
    #[arg(long, default_value_t = lernr::sim::scene::SimConfig::default().hfov_deg)]
    hfov: f64,
    /// Asset folder from scripts/fetch-assets.sh; default: $LERNR_ASSETS, then ~/.cache/lernr/sweethome3d.
    #[arg(long)]
    assets: Option<PathBuf>,
    #[command(flatten)]
    furniture: FurnitureArgs,
}

pub(super) fn run(args: SimArgs) -> Result<()> {
    let SimArgs {
        seed,
        walk_seed,
        split,
        output,
        frames,
        size,
        width,
        height,
        hfov,
        assets,
        furniture,
    } = args;
    let mut config = lernr::sim::scene::SimConfig {
        seed,
        walk_seed,
        split,
        width_px: width.unwrap_or(size),
        height_px: height.unwrap_or(size),
        hfov_deg: hfov,
        ..lernr::sim::scene::SimConfig::default()
    };
    config.walk.frames = frames;
    simulate(config, &output, assets, &furniture.sources())
}

fn simulate(
    mut config: lernr::sim::scene::SimConfig,
    output: &Path,
    assets: Option<PathBuf>,
    sources: &lernr::sim::sources::FurnitureSources,
) -> Result<()> {
    use lernr::sim::scene::{prepare, write_simulation};
    let dir = assets.unwrap_or_else(lernr::sim::catalog::default_assets_dir);
    let library = lernr::sim::catalog::AssetLibrary::open_with(&dir, sources)?;
    let (seed, frames) = (config.seed, config.walk.frames);
    config.walk.frames = frames;
    let t0 = std::time::Instant::now();
    let sim = prepare(&library, &config)?;
    tracing::info!(
        "seed {seed}: {:.1} x {:.1} m, {} rooms, {} objects, {} triangles, prepared in {:.2} s",
        sim.layout.size_m[0],
        sim.layout.size_m[1],
        sim.layout.rooms.len(),
        sim.layout.objects.len(),
        sim.world.triangle_count(),
        t0.elapsed().as_secs_f64()
    );
    let bar = progress(sim.states.len() as u64, "rendering", "frames");
    let report = write_simulation(&sim, output, &|done| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    println!(
        "wrote {} frames ({}x{}, {}° field of view) of a {:.1} x {:.1} m apartment with {} objects to {} ({:.0} frames/s rendering)",
        report.frames,
        config.width_px,
        config.height_px,
        config.hfov_deg,
        sim.layout.size_m[0],
        sim.layout.size_m[1],
        sim.layout.objects.len(),
        output.display(),
        report.frames_per_second
    );
    Ok(())
}

#[derive(clap::Args)]
pub(super) struct ClassesArgs {
    /// Asset folder (as for `sim`).
    #[arg(long)]
    assets: Option<PathBuf>,
    /// Also list every model: class, split, library, catalogue id, name and size, and the held-out models
    /// left out of eval scenes with the reason.
    #[arg(long)]
    models: bool,
    /// Write a picture of the models (each alone, from the front-right) to this PNG: every model of the
    /// vocabulary, or those of --class / --library.
    #[arg(long)]
    gallery: Option<PathBuf>,
    /// With --gallery: only this class.
    #[arg(long)]
    class: Option<String>,
    /// With --gallery: only these libraries, comma-separated (`Scopia`, `almond`, `procedural`, …).
    #[arg(long, value_delimiter = ',')]
    library: Vec<String>,
    /// With --gallery: models per row.
    #[arg(long, default_value_t = 8)]
    columns: usize,
    /// With --gallery: side of each model's picture, pixels.
    #[arg(long, default_value_t = lernr::sim::gallery::TILE_PX, value_parser = clap::value_parser!(u32).range(32..=1024))]
    tile: u32,
    #[command(flatten)]
    furniture: FurnitureArgs,
}

pub(super) fn run_classes(args: ClassesArgs) -> Result<()> {
    let ClassesArgs {
        assets,
        models,
        gallery,
        class,
        library: only_library,
        columns,
        tile,
        furniture,
    } = args;
    use lernr::sim::classes::Split;
    let dir = assets.unwrap_or_else(lernr::sim::catalog::default_assets_dir);
    let library = lernr::sim::catalog::AssetLibrary::open_with(&dir, &furniture.sources())?;
    let vocab = lernr::sim::classes::Vocabulary::of_library(&library);
    println!(
        "{} catalogue models (Sweet Home 3D) and {} training-only pieces ({}) in {}",
        library.furniture.len(),
        library.extra.len(),
        library.sources.describe(),
        dir.display()
    );
    // Models per class, library and split.
    let mut libraries: Vec<&str> = vocab
        .models
        .iter()
        .map(|m| m.entry.library.as_str())
        .collect();
    libraries.sort();
    libraries.dedup();
    let header: String = libraries.iter().map(|l| format!(" {:>10.10}", l)).collect();
    println!(
        "{:<16} {:>5} {:>5} |{header}  (train models per library)",
        "class", "train", "eval"
    );
    for (class, train, eval) in vocab.counts() {
        let per: String = libraries
            .iter()
            .map(|l| {
                let n = vocab
                    .models
                    .iter()
                    .filter(|m| {
                        m.class == class && m.split == Split::Train && m.entry.library == *l
                    })
                    .count();
                format!(" {n:>10}")
            })
            .collect();
        println!("{:<16} {train:>5} {eval:>5} |{per}", class.name());
    }
    println!(
        "{} held-out models left out of eval scenes (shaped like another class; `--models` lists them and why)",
        vocab.left_out.len()
    );
    if models {
        let line = |m: &lernr::sim::classes::ClassModel| {
            let e = &m.entry;
            format!(
                "{:<16} {:<5} {:<12.12} {:<44} {:<28} {:>4.0} x {:>4.0} x {:>4.0} cm",
                m.class.name(),
                m.split.name(),
                e.library,
                e.id,
                e.name,
                e.width_cm,
                e.depth_cm,
                e.height_cm
            )
        };
        println!(
            "\n{:<16} {:<5} {:<12} {:<44} {:<28} width x depth x height",
            "class", "split", "library", "id", "name"
        );
        for m in &vocab.models {
            println!("{}", line(m));
        }
        println!("\nheld-out models left out of eval scenes:");
        for (m, reason) in &vocab.left_out {
            println!("{}  ({reason})", line(m));
        }
    }
    if let Some(path) = gallery {
        let chosen: Vec<&lernr::sim::classes::ClassModel> = vocab
            .models
            .iter()
            .filter(|m| class.as_deref().is_none_or(|c| m.class.name() == c))
            .filter(|m| only_library.is_empty() || only_library.contains(&m.entry.library))
            .collect();
        anyhow::ensure!(
            !chosen.is_empty(),
            "no model matches --class / --library (class names as `lernr classes` lists them, e.g. potted_plant)"
        );
        let bar = progress(chosen.len() as u64, "rendering the gallery", "models");
        let sheet = lernr::sim::gallery::model_sheet(&chosen, columns.max(1), tile, &|done| {
            bar.set_position(done as u64)
        })?;
        bar.finish_and_clear();
        sheet
            .save(&path)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
        println!("wrote {} ({} models)", path.display(), chosen.len());
    }
    Ok(())
}
