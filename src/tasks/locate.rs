//! `lernr locate` as a pipeline: a picture (and its depth) in, where it was taken out.
//!
//! With depth the query is localized on the map's RNR latents ([`crate::query::locate`]): position, heading,
//! confidence and distinct candidates. Without depth the query cannot be splatted into a latent map, so lernr
//! says so and — when the map has vision-language channels — answers with the picture query instead
//! ([`crate::query::Searcher::search_image`]): where things like the picture are, without a heading. It never
//! guesses a depth.

use std::path::PathBuf;

use serde::Serialize;

use crate::core::error::{Error, Result};
use crate::core::geometry::Intrinsics;
use crate::core::trajectory::load_rgbd_files;
use crate::map::LatentMap;
use crate::models::locator::LocatorNet;
use crate::models::RnrModel;
use crate::query::locate::{LocateConfig, Location, Locator, QueryPatch};
use crate::query::{QueryConfig, QueryResult, ScoreMode, Searcher};
use crate::vl::VisionLanguage;

/// Depth PNG units per metre when none is given (millimetres: TUM uses 5000, ScanNet and lernr's own
/// trajectories 1000).
pub const DEFAULT_QUERY_DEPTH_SCALE: f64 = 1000.0;

/// What to localize.
#[derive(Debug, Clone)]
pub struct LocateRequest {
    /// The picture (8-bit PNG or JPEG).
    pub picture: PathBuf,
    /// Its depth, registered to it and of its size (16-bit PNG or float `.npy` of metres).
    pub depth: Option<PathBuf>,
    /// Depth PNG units per metre.
    pub depth_scale: f64,
    /// `fx, fy, cx, cy` of the picture in pixels; `None`: a 90° horizontal field of view, principal point at
    /// the centre (RNR-Map's and the simulator's camera), reported as assumed.
    pub intrinsics: Option<[f64; 4]>,
    pub config: LocateConfig,
}

/// How a picture was answered.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "answer", rename_all = "snake_case")]
pub enum LocateAnswer {
    /// Where the camera was, from the RNR latents.
    Pose {
        location: Location,
        /// Which localizer answered: "training-free" or "learned (its weights)".
        localizer: String,
        /// The camera the query was read with.
        intrinsics: Intrinsics,
        /// Whether those intrinsics were assumed (no `--intrinsics`).
        intrinsics_assumed: bool,
        /// The query's own cells (for the picture); not serialised.
        #[serde(skip)]
        query: QueryPatch,
    },
    /// No depth: the vision-language picture query instead — where things like the picture are, no heading.
    PictureOnly {
        /// Why there is no pose.
        reason: String,
        result: QueryResult,
    },
}

/// The intrinsics of a `width × height` picture: given, or a 90° horizontal field of view centred.
pub fn query_intrinsics(
    width: usize,
    height: usize,
    given: Option<[f64; 4]>,
) -> (Intrinsics, bool) {
    let (w, h) = (width as f64, height as f64);
    let [fx, fy, cx, cy] = given.unwrap_or([w / 2.0, w / 2.0, w / 2.0, h / 2.0]);
    let intrinsics = Intrinsics {
        width: width as u32,
        height: height as u32,
        fx,
        fy,
        cx,
        cy,
    };
    (intrinsics, given.is_none())
}

/// Answers `request` on `map`: with depth, the localizer — learned with `net`, else training-free — (`model`
/// must be the map's encoder); without, the picture query with `vl` (which must be the map's vision-language
/// model), or an error saying what is missing.
pub fn locate_picture(
    model: &RnrModel,
    map: &LatentMap,
    vl: Option<&dyn VisionLanguage>,
    net: Option<&LocatorNet>,
    request: &LocateRequest,
) -> Result<LocateAnswer> {
    let Some(depth_path) = &request.depth else {
        let reason = "no depth image: the picture cannot be placed in a latent map of its own, so there is \
                      no camera pose; this is the vision-language picture query (where things like it are, \
                      no heading)"
            .to_string();
        let Some(vl) = vl else {
            return Err(Error::Input(format!(
                "no depth image: give the picture's depth (--depth) to localize it{}",
                if map.vl.is_some() {
                    ""
                } else {
                    "; the map has no vision-language channels to search the picture in instead"
                }
            )));
        };
        let img = crate::core::image::open_image(&request.picture)
            .map_err(|e| Error::Image {
                path: request.picture.clone(),
                msg: format!("cannot read the picture: {e}"),
            })?
            .to_rgb8();
        let searcher = Searcher::new(
            vl,
            QueryConfig {
                max_candidates: request.config.candidates,
                ..QueryConfig::for_model(vl, None, Some(ScoreMode::Cosine))
            },
        )?;
        let start = crate::planning::start_position_m(map, None).unwrap_or((0.0, 0.0));
        let label = request.picture.display().to_string();
        let result = searcher.search_image(map, &label, &img, start)?;
        return Ok(LocateAnswer::PictureOnly { reason, result });
    };
    let frame = load_rgbd_files(&request.picture, depth_path, request.depth_scale)?;
    let (intrinsics, intrinsics_assumed) =
        query_intrinsics(frame.width, frame.height, request.intrinsics);
    let (w, h) = (frame.width as f64, frame.height as f64);
    if !(intrinsics.fx > 0.0
        && intrinsics.fy > 0.0
        && (0.0..=w).contains(&intrinsics.cx)
        && (0.0..=h).contains(&intrinsics.cy))
    {
        return Err(Error::Config(format!(
            "intrinsics fx={} fy={} cx={} cy={} do not fit the {}x{} picture {}: focal lengths must be > 0 \
             and the principal point inside the picture",
            intrinsics.fx,
            intrinsics.fy,
            intrinsics.cx,
            intrinsics.cy,
            frame.width,
            frame.height,
            request.picture.display()
        )));
    }
    let locator = match net {
        Some(net) => Locator::learned(map, request.config, net)?,
        None => Locator::new(map, request.config)?,
    };
    locator.check_model(model)?;
    let query =
        QueryPatch::from_frame(model, map, &frame, intrinsics, request.config.query_range_m)?;
    let location = locator.locate(&query)?;
    Ok(LocateAnswer::Pose {
        location,
        localizer: match net {
            Some(net) => format!("learned ({})", net.path.display()),
            None => "training-free".into(),
        },
        intrinsics,
        intrinsics_assumed,
        query,
    })
}
