//! # lernr — Le-RNR-Map in pure Rust
//!
//! Renderable neural radiance maps with language queries, on the CPU with candle: RGB-D frames with their
//! poses are fused into a top-down grid of RNR-Map latents (a GSN-style decoder renders views from them at any
//! pose) and vision-language codes; the map is then searched in words or with a picture, a path is planned
//! to what was found, and the views along it are rendered.
//!
//! ## Use it as a library
//!
//! The types a robot application needs are re-exported here; `examples/library_quickstart.rs` runs the whole
//! flow in memory (a simulated walk → map → save/load → query in words and with a picture → path → view):
//!
//! ```no_run
//! use lernr::{
//!     find_weights, load_map, render_view, save_map, start_position_m, FusionMode, GridSpec, HeightConfig,
//!     LocateConfig, Locator, MapBuilder, QueryConfig, RgbdFrame, RnrModel, Searcher, Trajectory, VlSource,
//! };
//!
//! # fn main() -> lernr::Result<()> {
//! let model = RnrModel::load(&find_weights(None)?)?; // $LERNR_RNR_WEIGHTS or models/rnr/
//! // A real recording without CLIP weights: the household model's ImageNet bridge alone. Simulated
//! // apartments: VlSource::household_default(); real CLIP weights: VlSource::Clip { .. }.
//! let vl = VlSource::household_with_bridge(1.0).load()?;
//! let trajectory = Trajectory::open("my-recording")?; // or frames straight from the camera
//! let first_pose = trajectory.frames[0].camera_to_world;
//! let mut builder = MapBuilder::new(
//!     &model,
//!     trajectory.intrinsics,
//!     &first_pose,
//!     GridSpec::default(),
//!     HeightConfig::default(),
//!     FusionMode::Mean,
//! )?
//! .with_vision_language(vl.as_ref(), vl.default_vl_mode())?;
//! for i in 0..trajectory.len() {
//!     let frame: RgbdFrame = trajectory.load_frame(i)?;
//!     builder.add_frame(frame, trajectory.frames[i].camera_to_world)?;
//! }
//! let map = builder.finish();
//! save_map(&map, std::path::Path::new("map.safetensors"))?;
//! let map = load_map(std::path::Path::new("map.safetensors"))?;
//!
//! let searcher = Searcher::new(vl.as_ref(), QueryConfig::for_model(vl.as_ref(), None, None))?;
//! let found = searcher.search_text(&map, "couch", start_position_m(&map, None)?)?;
//! if let Some(goal) = found.goal() {
//!     println!("couch at {:?} m (map frame), score {:.2}", goal.position_m, goal.score);
//! }
//! let view = render_view(&model, &map, &map.frame_poses[0], 64)?; // any camera_to_map pose
//! println!("rendered {0}x{0} rays of RGB and depth", view.rays_res);
//!
//! // Where was this picture taken? (its depth, the camera's intrinsics; the map's own RNR encoder)
//! let locator = Locator::new(&map, LocateConfig::default())?; // or Locator::learned(&map, cfg, &net)
//! let picture: RgbdFrame = trajectory.load_frame(7)?;
//! let found = locator.locate_frame(&model, &picture, trajectory.intrinsics)?;
//! if let Some(best) = found.best() {
//!     println!("taken at {:?} m heading {:.0}°, score {:.2}", best.position_m, best.heading_deg, best.score);
//! }
//! # Ok(())
//! # }
//! ```
//!
//! ## Layers
//!
//! Each folder under `src/` imports only from the layers below it (`scripts/check-layers.py` checks it in CI,
//! and that no two folders import each other). The data flow reads off the list: frames → encoders → map →
//! query → goal → path → renders.
//!
//! 1. [`core`] — errors, file helpers, the seeded rng, geometry (intrinsics, poses, the grid), images and
//!    drawing, the trajectory format, the dataset readers and world up, the object-label vocabulary, text helpers.
//! 2. [`kernels`] — the SIMD GEMM / convolution kernels and the fused linear layer.
//! 3. [`models`] — one folder or file per network (`rnr`, `clip`, `minilm`, `efficientnet_lite`, `household`,
//!    `llm`, `locator`); they know nothing of maps, queries or the simulator.
//! 4. [`vl`] — the vision-language interface ([`VisionLanguage`], score and channel modes) and its backends.
//! 5. [`map`] (fusion, height statistics, map file, rendering, pictures) and [`sim`] (the house simulator) —
//!    one layer; neither imports the other.
//! 6. [`planning`] (occupancy, object estimate, views, paths, the start position) and [`query`] (searches in
//!    words or pictures, affordance search with an LLM, where a picture was taken) — one layer; neither imports
//!    the other.
//! 7. [`tasks`] — pipelines that return data and report progress through callbacks: build (and extend), import,
//!    go, ask, eval, training (cargo feature `train`). Only the command line (`src/cli/`, the `lernr` binary) prints.
//! 8. [`serve`] (cargo feature `serve`, on by default) — `lernr serve`: the map viewer's page and JSON API over
//!    the tasks.
//!
//! ## Conventions
//!
//! Habitat / OpenGL, as RNR-Map: camera x right, y up, looking along -z; world y up unless the trajectory says
//! otherwise (`world_up`); poses are `camera_to_world` 4 × 4 rigid transforms in metres; the map frame is the
//! first camera with pitch and roll removed (y along world up); grid rows ↔ x, columns ↔ z (`docs/formats.md`).
//! Recordings in other layouts (TUM RGB-D, Replica, ScanNet) are read by [`read_recording`], which converts
//! their OpenCV camera axes (`docs/recordings.md`).

pub mod core;
pub mod kernels;
pub mod map;
pub mod models;
pub mod planning;
pub mod query;
#[cfg(feature = "serve")]
pub mod serve;
pub mod sim;
pub mod tasks;
pub mod vl;

pub use self::core::datasets::{read_recording, DatasetFormat, ReadOptions, ReadReport};
pub use self::core::error::{Error, Result};
pub use self::core::geometry::{GridSpec, Intrinsics, Pose};
pub use self::core::trajectory::{RgbdFrame, Trajectory, TrajectoryWriter};
pub use self::core::up::UpChoice;
pub use self::map::render::{render_view, RenderedView};
pub use self::map::{load_map, save_map, FusionMode, HeightConfig, LatentMap, MapBuilder, VlMode};
pub use self::models::rnr::find_weights;
pub use self::models::RnrModel;
pub use self::planning::{start_position_m, Occupancy, PlannedPath};
pub use self::query::locate::{LocateConfig, Location, Locator, PoseCandidate, QueryPatch};
pub use self::query::{Goal, QueryConfig, QueryResult, ScoreMode, Searcher};
pub use self::tasks::go::{go, GoConfig, GoPlan};
pub use self::vl::{VisionLanguage, VlSource};
