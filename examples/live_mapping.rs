//! A robot's live loop: frames arrive on a channel at the camera's rate, the map grows frame by frame, a
//! language query runs every N frames on the map built so far, and the map is saved atomically every M frames
//! (a crash never leaves a half-written map; `lernr build --extend MAP MORE_FRAMES` continues it later).
//!
//! ```sh
//! lernr sim --seed 3 --frames 200 -o /tmp/walk        # or lernr import tum ~/rgbd_dataset_freiburg1_room -o /tmp/walk
//! cargo run --release --example live_mapping -- /tmp/walk /tmp/live.safetensors [--query bed] [--fps 10] \
//!     [--query-every 50] [--save-every 25]
//! ```
//!
//! A thread stands in for the camera driver: it loads the trajectory's frames and sends them at `--fps`
//! (0: as fast as the map takes them). In a robot program the frames come from the camera's callback instead;
//! the consumer side is the same. Frames that queued up while the map was busy are encoded together (up to
//! `lernr build`'s batch of 8), so a map that falls behind the camera catches up at `lernr build`'s speed.
//! Prints the time per frame and per query, and the most frames that were waiting.

use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use lernr::core::up::resolve_up;
use lernr::tasks::build::DEFAULT_BATCH;
use lernr::{
    find_weights, save_map, start_position_m, Error, FusionMode, GridSpec, HeightConfig,
    MapBuilder, Pose, QueryConfig, RgbdFrame, RnrModel, Searcher, Trajectory, VlSource,
};

struct Args {
    trajectory: PathBuf,
    map: PathBuf,
    query: String,
    fps: f64,
    query_every: usize,
    save_every: usize,
}

fn parse_args() -> Result<Args, String> {
    let mut positional = Vec::new();
    let mut args = Args {
        trajectory: PathBuf::new(),
        map: PathBuf::new(),
        query: "bed".into(),
        fps: 10.0,
        query_every: 50,
        save_every: 25,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match a.as_str() {
            "--query" => args.query = value("--query")?,
            "--fps" => args.fps = value("--fps")?.parse().map_err(|e| format!("--fps: {e}"))?,
            "--query-every" => {
                args.query_every = value("--query-every")?
                    .parse()
                    .map_err(|e| format!("--query-every: {e}"))?
            }
            "--save-every" => {
                args.save_every = value("--save-every")?
                    .parse()
                    .map_err(|e| format!("--save-every: {e}"))?
            }
            _ => positional.push(PathBuf::from(a)),
        }
    }
    match <[PathBuf; 2]>::try_from(positional) {
        Ok([trajectory, map]) if args.query_every > 0 && args.save_every > 0 => Ok(Args {
            trajectory,
            map,
            ..args
        }),
        _ => Err(
            "usage: live_mapping TRAJECTORY MAP.safetensors [--query TEXT] [--fps F] [--query-every N] \
             [--save-every M] (N, M >= 1)"
                .into(),
        ),
    }
}

fn main() -> lernr::Result<()> {
    let args = parse_args().map_err(Error::Config)?;
    let model = RnrModel::load(&find_weights(None)?)?;
    let vl = VlSource::household_default().load()?;
    let trajectory = Trajectory::open(&args.trajectory)?;
    let (up, _) = resolve_up(None, &trajectory)?;

    // The camera: a thread sending (frame, pose) at the camera's rate.
    let (sender, frames) = mpsc::sync_channel::<lernr::Result<(RgbdFrame, Pose)>>(64);
    let camera_trajectory = trajectory.clone();
    let period = (args.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / args.fps));
    let camera = std::thread::spawn(move || {
        let start = Instant::now();
        for i in 0..camera_trajectory.len() {
            if let Some(p) = period {
                let due = start + p * i as u32;
                std::thread::sleep(due.saturating_duration_since(Instant::now()));
            }
            let frame = camera_trajectory
                .load_frame(i)
                .map(|f| (f, camera_trajectory.frames[i].camera_to_world));
            if sender.send(frame).is_err() {
                return;
            }
        }
    });

    // The robot: the map grows with every frame as it arrives.
    let query = QueryConfig::for_model(vl.as_ref(), None, None);
    let searcher = Searcher::new(vl.as_ref(), query)?;
    let mut builder: Option<MapBuilder> = None;
    let (mut frame_ms, mut query_ms, mut save_ms) = (Vec::new(), Vec::new(), Vec::new());
    let mut received = 0usize;
    let t0 = Instant::now();
    let mut backlog_max = 0usize;
    while let Ok(message) = frames.recv() {
        // The frame that arrived, and any that queued up meanwhile (when the map falls behind the camera), are
        // encoded together: a batch runs the encoder more efficiently than frames one by one.
        let mut batch = vec![message?];
        while batch.len() < DEFAULT_BATCH {
            match frames.try_recv() {
                Ok(m) => batch.push(m?),
                Err(_) => break,
            }
        }
        backlog_max = backlog_max.max(batch.len() - 1);
        let before = received;
        received += batch.len();
        let t = Instant::now();
        let b = match builder.as_mut() {
            Some(b) => b,
            None => builder.insert(
                MapBuilder::new(
                    &model,
                    trajectory.intrinsics,
                    &batch[0].1,
                    GridSpec::default(),
                    HeightConfig::default(),
                    FusionMode::Mean,
                )?
                .with_world_up(up, None)?
                .with_vision_language(vl.as_ref(), vl.default_vl_mode())?,
            ),
        };
        b.add_frames(&batch)?;
        let per_frame = t.elapsed().as_secs_f64() * 1e3 / batch.len() as f64;
        frame_ms.extend(std::iter::repeat_n(per_frame, batch.len()));
        // Crossed a multiple of N (or M) with this batch: query (save).
        let crossed = |every: usize| received / every > before / every;
        if crossed(args.query_every) {
            let t = Instant::now();
            let map = b.map();
            let found = searcher.search_text(map, &args.query, start_position_m(map, None)?)?;
            query_ms.push(t.elapsed().as_secs_f64() * 1e3);
            match found.goal() {
                Some(g) => println!(
                    "frame {received}: \"{}\" at ({:.2}, {:.2}) m, score {:.3} ({:.0} ms)",
                    args.query,
                    g.position_m.0,
                    g.position_m.1,
                    g.score,
                    query_ms.last().copied().unwrap_or_default()
                ),
                None => println!("frame {received}: \"{}\": nothing yet", args.query),
            }
        }
        if crossed(args.save_every) {
            let t = Instant::now();
            save_map(b.map(), &args.map)?;
            save_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    camera.join().expect("the camera thread does not panic");
    let Some(builder) = builder else {
        return Err(Error::Input("the trajectory sent no frame".into()));
    };
    let map = builder.finish();
    save_map(&map, &args.map)?;
    // Sorts in place: after `median`, the last element is the largest.
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    println!(
        "{received} frames in {:.1} s: time per frame median {:.1} ms (max {:.1}), at most {backlog_max} frames \
         waiting, query median {:.0} ms ({} queries), save median {:.0} ms; map saved to {} ({} of {} cells observed)",
        t0.elapsed().as_secs_f64(),
        median(&mut frame_ms),
        frame_ms.last().copied().unwrap_or(f64::NAN),
        median(&mut query_ms),
        query_ms.len(),
        median(&mut save_ms),
        args.map.display(),
        map.observed_cells(),
        map.grid.num_cells()
    );
    Ok(())
}
