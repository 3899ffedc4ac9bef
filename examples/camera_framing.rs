//! Which [`EncoderFraming`] suits non-square cameras, measured on the simulator. The RNR-Map encoder was trained
//! on Habitat's square 128 × 128, 90° frames; real RGB-D cameras are 4:3 with narrower fields of view. For each
//! seed, the same walk is filmed by four cameras — (a) 128 × 128 at 90° HFOV (the trained camera), (b) 160 × 120
//! at 90°, (c) 160 × 120 at 60° (TUM-like), (d) 120 × 160 portrait at 60° — and mapped with `Stretch` (whole frame
//! resized anisotropically) and with `CenterCrop` (the centred square only; the same as `Stretch` for (a)).
//! Every map then renders the same novel poses (random navigable spots and headings, as in
//! `sim_reconstruction`) with the decoder's own camera (square, 90° HFOV, 64 rays a side: the large model's
//! render resolution), and is scored against the simulator's 128 × 128 90° ground truth at that pose, 2 × 2
//! box-averaged to 64 × 64:
//! PSNR of RGB (dB, pixels where the truth has depth; per view, then averaged), depth mean absolute error (m,
//! pixels where the truth has depth and the render's opacity is ≥ 0.5), coverage (the share of truth-depth
//! pixels the map renders with opacity ≥ 0.5) and the map's observed cells. Prints the means over seeds and
//! per-seed values; `--out FILE` also writes them as JSON.
//!
//! `cargo run --release --features train --example camera_framing -- ASSETS WEIGHTS [--seeds 200,201,202,203]
//! [--frames 150] [--views 12] [--out results.json]`

use lernr::core::geometry::pose::{rigid_inverse, yaw_pose, Pose};
use lernr::core::geometry::{GridSpec, Intrinsics};
use lernr::core::rng::SimRng;
use lernr::map::render::render_view;
use lernr::map::{EncoderFraming, FusionMode, HeightConfig, LatentMap, MapBuilder};
use lernr::models::RnrModel;
use lernr::sim::catalog::AssetLibrary;
use lernr::sim::raster::render_all;
use lernr::sim::scene::{prepare, SimConfig};

/// (name, width, height, HFOV in degrees).
const CAMERAS: [(&str, u32, u32, f64); 4] = [
    ("128x128@90", 128, 128, 90.0),
    ("160x120@90", 160, 120, 90.0),
    ("160x120@60", 160, 120, 60.0),
    ("120x160@60", 120, 160, 60.0),
];
/// Rays a side of the renders (the large model's RGB is as wide).
const RAYS: usize = 64;

#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
struct Score {
    psnr_db: f64,
    depth_mae_m: f64,
    coverage: f64,
    observed_cells: f64,
}

/// Ground truth at the decoder's camera: `[3, R, R]` RGB and `[R, R]` depth (0 where any of the four is 0).
struct Truth {
    rgb: Vec<f32>,
    depth_m: Vec<f32>,
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: camera_framing ASSETS WEIGHTS [--seeds 200,201,202,203] [--frames 150] [--views 12] \
                 [--out results.json]";
    anyhow::ensure!(args.len() >= 2 && args.len().is_multiple_of(2), "{usage}");
    let (mut seeds, mut frames, mut views, mut out) = (vec![200u64, 201, 202, 203], 150, 12, None);
    for pair in args[2..].chunks(2) {
        match pair[0].as_str() {
            "--seeds" => {
                seeds = pair[1]
                    .split(',')
                    .map(str::parse)
                    .collect::<Result<_, _>>()?
            }
            "--frames" => frames = pair[1].parse()?,
            "--views" => views = pair[1].parse()?,
            "--out" => out = Some(pair[1].clone()),
            other => anyhow::bail!("unknown option {other}; {usage}"),
        }
    }
    let library = AssetLibrary::open(&args[0])?;
    let model = RnrModel::load(&args[1])?;
    let t_all = std::time::Instant::now();
    // (camera, framing) -> per-seed scores, in the order of `runs`.
    let mut runs: Vec<(&str, &str, Vec<Score>)> = Vec::new();
    for &seed in &seeds {
        let mut config = SimConfig::default();
        (config.seed, config.walk.frames) = (seed, frames);
        let mut sim = prepare(&library, &config)?;
        let poses = novel_poses(&sim, &config, views);
        let truths: Vec<Truth> = render_all(
            &sim.world,
            &poses,
            &Intrinsics::square_90deg(2 * RAYS as u32),
            config.max_depth_m,
        )
        .iter()
        .map(|f| downsample(&f.rgb, &f.depth_m, 2 * RAYS))
        .collect();
        let mut run = 0;
        for &(camera, width, height, hfov) in &CAMERAS {
            (sim.config.width_px, sim.config.height_px) = (width, height);
            sim.config.hfov_deg = hfov;
            let walk = sim.camera_frames();
            let framings: &[(&str, EncoderFraming)] = if width == height {
                &[("stretch=crop", EncoderFraming::Stretch)]
            } else {
                &[
                    ("stretch", EncoderFraming::Stretch),
                    ("center-crop", EncoderFraming::CenterCrop),
                ]
            };
            for &(name, framing) in framings {
                let t0 = std::time::Instant::now();
                let mut builder = MapBuilder::new(
                    &model,
                    sim.config.intrinsics(),
                    &walk[0].1,
                    GridSpec::default(),
                    HeightConfig {
                        camera_height_m: config.walk.camera_height_m,
                        ..HeightConfig::default()
                    },
                    FusionMode::Mean,
                )?
                .with_encoder_framing(framing)?;
                for chunk in walk.chunks(8) {
                    builder.add_frames(chunk)?;
                }
                let map = builder.finish();
                let built = t0.elapsed().as_secs_f64();
                let score = evaluate(&model, &map, &poses, &truths)?;
                eprintln!(
                    "seed {seed} {camera} {name}: {:.2} dB, depth MAE {:.3} m, coverage {:.3}, {} cells \
                     (built {built:.0} s, rendered {:.0} s)",
                    score.psnr_db,
                    score.depth_mae_m,
                    score.coverage,
                    score.observed_cells,
                    t0.elapsed().as_secs_f64() - built
                );
                if runs.len() <= run {
                    runs.push((camera, name, Vec::new()));
                }
                runs[run].2.push(score);
                run += 1;
            }
        }
    }
    println!(
        "\nmeans over seeds {seeds:?}, {frames} frames, {views} novel views each, {:.0} s in all",
        t_all.elapsed().as_secs_f64()
    );
    println!(
        "{:<11} {:<12} {:>8} {:>12} {:>9} {:>9}   per seed: PSNR dB / depth MAE m / observed cells",
        "camera", "framing", "PSNR dB", "depth MAE m", "coverage", "obs cells"
    );
    let mut json = Vec::new();
    for (camera, framing, scores) in &runs {
        let mean = |f: fn(&Score) -> f64| scores.iter().map(f).sum::<f64>() / scores.len() as f64;
        let m = Score {
            psnr_db: mean(|s| s.psnr_db),
            depth_mae_m: mean(|s| s.depth_mae_m),
            coverage: mean(|s| s.coverage),
            observed_cells: mean(|s| s.observed_cells),
        };
        let per_seed: Vec<String> = scores
            .iter()
            .map(|s| {
                format!(
                    "{:.2}/{:.3}/{:.0}",
                    s.psnr_db, s.depth_mae_m, s.observed_cells
                )
            })
            .collect();
        println!(
            "{camera:<11} {framing:<12} {:>8.2} {:>12.3} {:>9.3} {:>9.0}   {}",
            m.psnr_db,
            m.depth_mae_m,
            m.coverage,
            m.observed_cells,
            per_seed.join("  ")
        );
        json.push(serde_json::json!({
            "camera": camera, "framing": framing, "mean": m,
            "per_seed": seeds.iter().zip(scores).map(|(s, sc)| serde_json::json!({"seed": s, "score": sc}))
                .collect::<Vec<_>>(),
        }));
    }
    if let Some(path) = out {
        let doc = serde_json::json!({
            "seeds": seeds, "frames": frames, "views": views, "rays": RAYS,
            "seconds": t_all.elapsed().as_secs_f64(), "runs": json,
        });
        std::fs::write(&path, serde_json::to_string_pretty(&doc)?)?;
        println!("wrote {path}");
    }
    Ok(())
}

/// `n` random navigable spots with random headings, the same for every map of a seed.
fn novel_poses(sim: &lernr::sim::scene::Simulation, config: &SimConfig, n: usize) -> Vec<Pose> {
    let mut rng = SimRng::new(config.seed, 99);
    let free: Vec<(usize, usize)> = (0..sim.grid.rows)
        .flat_map(|r| (0..sim.grid.cols).map(move |c| (r, c)))
        .filter(|&(r, c)| sim.grid.is_free(r, c))
        .collect();
    (0..n)
        .map(|_| {
            let (r, c) = *rng.pick(&free);
            let p = sim.grid.center_of(r, c);
            let yaw = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
            yaw_pose(p[0], config.walk.camera_height_m, p[1], yaw)
        })
        .collect()
}

/// 2 × 2 box average of a `side × side` render to `[3, side/2, side/2]` RGB and depth.
fn downsample(rgb: &[[f32; 3]], depth: &[f32], side: usize) -> Truth {
    let h = side / 2;
    let mut t = Truth {
        rgb: vec![0.0; 3 * h * h],
        depth_m: vec![0.0; h * h],
    };
    for y in 0..h {
        for x in 0..h {
            let px = [
                (2 * y, 2 * x),
                (2 * y, 2 * x + 1),
                (2 * y + 1, 2 * x),
                (2 * y + 1, 2 * x + 1),
            ]
            .map(|(r, c)| r * side + c);
            for (k, plane) in t.rgb.chunks_mut(h * h).enumerate() {
                plane[y * h + x] = px.iter().map(|&i| rgb[i][k].clamp(0.0, 1.0)).sum::<f32>() / 4.0;
            }
            if px.iter().all(|&i| depth[i] > 0.0) {
                t.depth_m[y * h + x] = px.iter().map(|&i| depth[i]).sum::<f32>() / 4.0;
            }
        }
    }
    t
}

/// Renders every pose from `map` and scores it against its truth.
fn evaluate(
    model: &RnrModel,
    map: &LatentMap,
    poses: &[Pose],
    truths: &[Truth],
) -> anyhow::Result<Score> {
    let world_to_map = rigid_inverse(&map.map_to_world);
    let (mut psnr, mut abs_err, mut seen, mut valid) = (0.0, 0.0, 0usize, 0usize);
    for (pose, truth) in poses.iter().zip(truths) {
        let view = render_view(model, map, &(world_to_map * pose), RAYS)?;
        anyhow::ensure!(
            view.rgb_res == RAYS,
            "expected the large model (RGB as wide as the rays)"
        );
        let n = RAYS * RAYS;
        let (mut se, mut count) = (0.0f64, 0usize);
        for p in (0..n).filter(|&p| truth.depth_m[p] > 0.0) {
            for k in 0..3 {
                let e = (view.rgb[k * n + p].clamp(0.0, 1.0) - truth.rgb[k * n + p]) as f64;
                se += e * e;
            }
            count += 1;
            if view.opacity[p] >= 0.5 {
                seen += 1;
                abs_err += (view.depth_m[p] - truth.depth_m[p]).abs() as f64;
            }
        }
        valid += count;
        psnr += 10.0 * (1.0 / (se / (3 * count.max(1)) as f64).max(1e-10)).log10();
    }
    Ok(Score {
        psnr_db: psnr / poses.len() as f64,
        depth_mae_m: abs_err / seen.max(1) as f64,
        coverage: seen as f64 / valid.max(1) as f64,
        observed_cells: map.observed_cells() as f64,
    })
}
