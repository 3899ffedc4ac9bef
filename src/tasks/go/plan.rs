//! `lernr go` as a pipeline: every leg of a query, and the pictures of the plan.

#[allow(unused_imports)]
use super::*;
use crate::vl::VisionLanguage;
use crate::{Error, Result};

/// What [`go`] found and planned: one leg per candidate of a single item, or one per item, chained.
#[derive(Debug, Clone)]
pub struct GoPlan {
    /// The items searched, in order ("chair, couch" → two).
    pub items: Vec<String>,
    /// Where the first leg starts, map frame (x, z) metres.
    pub start_m: (f64, f64),
    /// The occupancy every leg was planned on.
    pub occupancy: crate::planning::Occupancy,
    /// Each leg with the goal it went to.
    pub legs: Vec<(crate::query::Goal, GoLeg)>,
}

/// `lernr go` as a pipeline: searches `query` (comma-separated items visited one after another) on `map`
/// from `start_m` ([`crate::planning::start_position_m`]) and plans a leg to each goal with `go_to` — to each
/// of the first `candidates` goals of a single item (ambiguous queries), or to the best goal of every item,
/// each leg starting where the last one ended. `query_cfg` scores the cells and gives the negatives of the
/// saliency ([`crate::query::QueryConfig::for_model`]; its `max_candidates` is set from `candidates`).
/// `progress` is told of every render ([`GoProgress`]).
#[allow(clippy::too_many_arguments)]
pub fn go(
    model: &crate::models::RnrModel,
    map: &crate::map::LatentMap,
    vl: &dyn VisionLanguage,
    query: &str,
    start_m: (f64, f64),
    candidates: usize,
    query_cfg: &crate::query::QueryConfig,
    cfg: &GoConfig,
    progress: &dyn Fn(&GoProgress),
) -> Result<GoPlan> {
    plan_legs(
        model, map, vl, query, start_m, candidates, None, query_cfg, cfg, progress,
    )
}

/// [`go`] to one candidate of a single item: the `candidate`-th best goal (1-based) of `item`, as a viewer does
/// when someone picks a candidate from the list. Errors when the map has fewer candidates (up to
/// `query_cfg.threshold`).
#[allow(clippy::too_many_arguments)]
pub fn go_to_candidate(
    model: &crate::models::RnrModel,
    map: &crate::map::LatentMap,
    vl: &dyn VisionLanguage,
    item: &str,
    start_m: (f64, f64),
    candidate: usize,
    query_cfg: &crate::query::QueryConfig,
    cfg: &GoConfig,
    progress: &dyn Fn(&GoProgress),
) -> Result<GoPlan> {
    if candidate == 0 {
        return Err(Error::Input("candidates are numbered from 1".into()));
    }
    let items = crate::core::text::split_list(item);
    if items.len() != 1 {
        return Err(Error::Input(format!(
            "a candidate is of a single item; \"{item}\" has {}",
            items.len()
        )));
    }
    plan_legs(
        model,
        map,
        vl,
        item,
        start_m,
        candidate,
        Some(candidate - 1),
        query_cfg,
        cfg,
        progress,
    )
}

#[allow(clippy::too_many_arguments)]
fn plan_legs(
    model: &crate::models::RnrModel,
    map: &crate::map::LatentMap,
    vl: &dyn VisionLanguage,
    query: &str,
    start_m: (f64, f64),
    candidates: usize,
    only_candidate: Option<usize>,
    query_cfg: &crate::query::QueryConfig,
    cfg: &GoConfig,
    progress: &dyn Fn(&GoProgress),
) -> Result<GoPlan> {
    let items = crate::core::text::split_list(query);
    if items.is_empty() {
        return Err(Error::Input("the query is empty".into()));
    }
    if items.len() > 1 && candidates > 1 {
        return Err(Error::Config(format!(
            "--candidates applies to a single item; \"{query}\" has {}",
            items.len()
        )));
    }
    let query_cfg = crate::query::QueryConfig {
        max_candidates: candidates.max(1),
        ..query_cfg.clone()
    };
    let searcher = crate::query::Searcher::new(vl, query_cfg.clone())?;
    if query_cfg.negatives.is_empty() {
        return Err(Error::Config(
            "go needs at least one negative prompt: the final view's heading and saliency compare the query with \
             them (even where the map's cosine score does not)"
                .into(),
        ));
    }
    let negative_refs: Vec<&str> = query_cfg.negatives.iter().map(String::as_str).collect();
    let negative_embeddings = vl.embed_texts(&negative_refs)?;
    let occupancy = crate::planning::Occupancy::from_map(map, cfg.occupancy);
    let total = if only_candidate.is_some() {
        1
    } else if items.len() == 1 {
        candidates.max(1)
    } else {
        items.len()
    };
    let mut legs = Vec::new();
    let mut from_m = start_m;
    for item in &items {
        let result = searcher.search_text(map, item, from_m)?;
        if result.candidates.is_empty() {
            return Err(Error::Input(format!(
                "nothing on the map matches \"{item}\" (no observed cell)"
            )));
        }
        let embedding = vl.embed_texts(&[item.as_str()])?.remove(0);
        let targets: Vec<_> = match only_candidate {
            Some(k) => vec![result.candidates.get(k).cloned().ok_or_else(|| {
                Error::Input(format!(
                    "\"{item}\" has {} candidate(s) on the map, not {}",
                    result.candidates.len(),
                    k + 1
                ))
            })?],
            None if items.len() == 1 => result.candidates.clone(),
            None => result.candidates[..1].to_vec(),
        };
        for (k, goal) in targets.iter().enumerate() {
            let leg = go_to(
                model,
                map,
                &occupancy,
                vl,
                item,
                &embedding,
                &negative_embeddings,
                &result.scores,
                from_m,
                goal.cell,
                cfg,
                &|stage, done, n| {
                    progress(&GoProgress {
                        leg: legs.len() + 1,
                        legs: total.max(legs.len() + 1),
                        stage,
                        done,
                        total: n,
                    })
                },
            )
            .map_err(|e| {
                e.context(format!(
                    "planning to \"{item}\" candidate {}",
                    only_candidate.unwrap_or(k) + 1
                ))
            })?;
            if items.len() > 1 {
                from_m = *leg.path.points_m.last().unwrap_or(&from_m);
            }
            legs.push((goal.clone(), leg));
            progress(&GoProgress {
                leg: legs.len(),
                legs: total.max(legs.len()),
                stage: "done",
                done: 1,
                total: 1,
            });
        }
    }
    Ok(GoPlan {
        items,
        start_m,
        occupancy,
        legs,
    })
}

impl GoPlan {
    /// The top-down picture of the occupancy with every leg's path and object.
    pub fn topdown(&self) -> image::RgbImage {
        let marks: Vec<_> = self
            .legs
            .iter()
            .map(|(_, leg)| (&leg.path, Some(&leg.object)))
            .collect();
        crate::planning::occupancy_picture(&self.occupancy, &marks, None, 6)
    }

    /// Where leg `i`'s files go, relative to the output folder: the folder itself for a single leg, else
    /// `candidate-K` (candidates of one item) or `leg-K` (items).
    pub fn leg_folder(&self, i: usize) -> Option<String> {
        if self.legs.len() == 1 {
            None
        } else if self.items.len() == 1 {
            Some(format!("candidate-{}", i + 1))
        } else {
            Some(format!("leg-{}", i + 1))
        }
    }

    /// Leg `i`'s rendered views as pictures (RGB), `view_res` pixels a side.
    pub fn leg_views(&self, i: usize) -> Vec<image::RgbImage> {
        let leg = &self.legs[i].1;
        leg.views
            .iter()
            .map(|v| crate::core::image::rgb_to_image(v, leg.view_res, leg.view_res))
            .collect()
    }

    /// Leg `i`'s rendered views as pictures (RGB), and as the frames of its GIF: each view beside the top-down
    /// picture with the robot's cell, captioned with the distance walked (`step_m` apart) or "facing it".
    pub fn leg_frames(
        &self,
        map: &crate::map::LatentMap,
        i: usize,
        step_m: f64,
    ) -> (Vec<image::RgbImage>, Vec<image::RgbImage>) {
        let leg = &self.legs[i].1;
        let views = self.leg_views(i);
        let mut frames = Vec::with_capacity(views.len());
        for (k, img) in views.iter().enumerate() {
            let p = leg.poses_map[k];
            let robot = map.grid.cell_of(p[3] as f32, p[11] as f32);
            let td = crate::planning::occupancy_picture(
                &self.occupancy,
                &[(&leg.path, Some(&leg.object))],
                robot,
                6,
            );
            let caption = if k + 1 == leg.views.len() {
                format!("{}: facing it", leg.query)
            } else {
                format!(
                    "{}: {:.1} of {:.1} m",
                    leg.query,
                    (k as f64 * step_m).min(leg.path.length_m),
                    leg.path.length_m
                )
            };
            frames.push(preview_frame(img, &td, &caption));
        }
        (views, frames)
    }

    /// Leg `i`'s final view with its saliency overlaid, `out_px` wide.
    pub fn leg_saliency_picture(&self, i: usize, out_px: u32) -> image::RgbImage {
        let leg = &self.legs[i].1;
        let (gh, gw) = leg.saliency_grid;
        saliency_picture(&leg.final_view, leg.view_res, &leg.saliency, gh, gw, out_px)
    }
}
