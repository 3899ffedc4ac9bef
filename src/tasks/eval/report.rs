//! What an evaluation reports: summaries per method, class and scene, the markdown tables, episode pictures.

use serde::Serialize;

use crate::core::geometry::pose::rigid_inverse;
use crate::map::{LatentMap, VlMode};
use crate::query::ScoreMode;
use crate::sim::classes::{ObjectClass, Split};
use crate::sim::layout::Rect;

use super::*;

/// Le-RNR-Map's Table 1 (object search on Gibson with CLIP): success rate over its six ObjectNav classes.
pub const PAPER_OBJECTNAV_SUCCESS: f64 = 0.72;
/// Le-RNR-Map's Table 1: mean distance to success, metres.
pub const PAPER_OBJECTNAV_DTS_M: f64 = 1.31;

/// Mean success, mean DTS and success at N candidates of a set of episodes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Summary {
    pub episodes: usize,
    pub success: f64,
    pub dts_m: f64,
    pub success_at: [f64; 4],
}

/// Summarises episodes.
pub(crate) fn summarize<'a>(episodes: impl IntoIterator<Item = &'a Episode>) -> Summary {
    let list: Vec<&Episode> = episodes.into_iter().collect();
    let n = list.len();
    if n == 0 {
        return Summary::default();
    }
    let dts = list.iter().map(|e| e.score.dts_m).sum::<f64>();
    Summary {
        episodes: n,
        success: list.iter().filter(|e| e.score.success).count() as f64 / n as f64,
        dts_m: dts / n as f64,
        success_at: std::array::from_fn(|k| {
            list.iter().filter(|e| e.success_at[k]).count() as f64 / n as f64
        }),
    }
}

/// The goal picture for one episode: the map's scores (viridis), the class's footprints (white) and their
/// 1 m dilation (light outline), the goal (red star, or yellow when it succeeded).
pub(crate) fn episode_picture(
    map: &LatentMap,
    scores: &[f32],
    footprints: &[Rect],
    goal_xz: Option<[f64; 2]>,
    success: bool,
    title: &str,
) -> image::RgbImage {
    let s = map.grid.size_cells;
    let observed: Vec<usize> = (0..s * s).filter(|&c| map.rnr_count[c] > 0).collect();
    let (mut r0, mut r1, mut q0, mut q1) = (s, 0, s, 0);
    for &c in &observed {
        r0 = r0.min(c / s);
        r1 = r1.max(c / s);
        q0 = q0.min(c % s);
        q1 = q1.max(c % s);
    }
    if observed.is_empty() {
        (r0, r1, q0, q1) = (0, s - 1, 0, s - 1);
    }
    let (r0, q0, r1, q1) = (
        r0.saturating_sub(4),
        q0.saturating_sub(4),
        (r1 + 4).min(s - 1),
        (q1 + 4).min(s - 1),
    );
    let px = 8u32;
    let (w, h) = ((r1 - r0 + 1) as u32 * px, (q1 - q0 + 1) as u32 * px);
    let header = 20;
    let mut img = image::RgbImage::from_pixel(w.max(200), h + header, image::Rgb([255, 255, 255]));
    let max = scores.iter().cloned().fold(0f32, f32::max).max(1e-6);
    let world_to_map = rigid_inverse(&map.map_to_world);
    let sub = px as usize;
    for q in q0..=q1 {
        for r in r0..=r1 {
            let cell = r * s + q;
            let base = if map.rnr_count[cell] == 0 {
                [45, 45, 45]
            } else {
                crate::core::draw::colormap(scores.get(cell).copied().unwrap_or(0.0) / max)
            };
            for dy in 0..sub {
                for dx in 0..sub {
                    // Sub-cell sample position in the map frame → world.
                    let (cx, cz) = map.grid.cell_corner_m(r, q);
                    let x = cx + (dx as f64 + 0.5) / sub as f64 * map.grid.cell_size_m;
                    let z = cz + (dy as f64 + 0.5) / sub as f64 * map.grid.cell_size_m;
                    let p = map.map_to_world * nalgebra::Vector4::new(x, 0.0, z, 1.0);
                    let d = footprints
                        .iter()
                        .map(|f| distance_to_rect([p[0], p[2]], f))
                        .fold(f64::INFINITY, f64::min);
                    let colour = if d == 0.0 {
                        [255, 255, 255]
                    } else if (d - GOAL_DILATION_M).abs() < 0.06 {
                        [230, 230, 230]
                    } else {
                        base
                    };
                    img.put_pixel(
                        (r - r0) as u32 * px + dx as u32,
                        header + (q - q0) as u32 * px + dy as u32,
                        image::Rgb(colour),
                    );
                }
            }
        }
    }
    if let Some([gx, gz]) = goal_xz {
        let m = world_to_map * nalgebra::Vector4::new(gx, 0.0, gz, 1.0);
        let (c0x, c0z) = map.grid.cell_corner_m(r0, q0);
        let fx = ((m[0] - c0x) / map.grid.cell_size_m) as f32 * px as f32;
        let fy = header as f32 + ((m[2] - c0z) / map.grid.cell_size_m) as f32 * px as f32;
        let colour = if success {
            [255, 220, 0]
        } else {
            [230, 30, 30]
        };
        crate::core::draw::draw_star(&mut img, fx, fy, 7.0, colour);
    }
    crate::core::draw::draw_text(&mut img, 4, 4, title, 2, [0, 0, 0]);
    img
}

/// The whole evaluation: per-scene results and summaries.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub backend: String,
    pub vl_mode: VlMode,
    /// How the maps weighed the dense patches (the backend's [`VisionLanguage::patch_weighting`]).
    pub patch_weighting: crate::vl::PatchWeighting,
    pub score: ScoreMode,
    pub negatives: Vec<String>,
    pub split: Split,
    pub seeds: Vec<u64>,
    /// Per method, over all episodes.
    pub overall: Vec<(Method, Summary)>,
    /// Per method, over the episodes of the paper's six ObjectNav classes ([`ObjectClass::OBJECTNAV`]), to set
    /// beside Le-RNR-Map's Table 1 like for like.
    pub objectnav: Vec<(Method, Summary)>,
    /// Per method and class.
    pub per_class: Vec<(Method, ObjectClass, Summary)>,
    /// Per method and scene seed.
    pub per_scene: Vec<(Method, u64, Summary)>,
    pub scenes: Vec<SceneResult>,
    /// Path previews checked against the simulator (with `--previews`).
    pub previews: Vec<PreviewCheck>,
    pub seconds: f64,
}

impl EvalReport {
    /// Summaries of finished scenes.
    pub fn new(cfg: &EvalConfig, backend: &str, scenes: Vec<SceneResult>, seconds: f64) -> Self {
        let all: Vec<&Episode> = scenes.iter().flat_map(|s| &s.episodes).collect();
        let overall = Method::ALL
            .iter()
            .map(|&m| (m, summarize(all.iter().copied().filter(|e| e.method == m))))
            .collect();
        let objectnav = Method::ALL
            .iter()
            .map(|&m| {
                let episodes = all
                    .iter()
                    .copied()
                    .filter(|e| e.method == m && ObjectClass::OBJECTNAV.contains(&e.class));
                (m, summarize(episodes))
            })
            .collect();
        let mut classes: Vec<ObjectClass> = all.iter().map(|e| e.class).collect();
        classes.sort();
        classes.dedup();
        let per_class = Method::ALL
            .iter()
            .flat_map(|&m| classes.iter().map(move |&c| (m, c)))
            .map(|(m, c)| {
                let s = summarize(
                    all.iter()
                        .copied()
                        .filter(|e| e.method == m && e.class == c),
                );
                (m, c, s)
            })
            .collect();
        let per_scene = Method::ALL
            .iter()
            .flat_map(|&m| scenes.iter().map(move |s| (m, s.seed)))
            .map(|(m, seed)| {
                let s = summarize(
                    all.iter()
                        .copied()
                        .filter(|e| e.method == m && e.seed == seed),
                );
                (m, seed, s)
            })
            .collect();
        EvalReport {
            backend: backend.to_string(),
            vl_mode: cfg.vl_mode,
            patch_weighting: scenes
                .iter()
                .find_map(|s| s.map.as_ref()?.vl.as_ref().map(|v| v.weighting))
                .unwrap_or_default(),
            score: cfg.score,
            negatives: cfg.negatives.clone(),
            split: cfg.split,
            seeds: scenes.iter().map(|s| s.seed).collect(),
            overall,
            objectnav,
            per_class,
            per_scene,
            scenes,
            previews: Vec::new(),
            seconds,
        }
    }

    /// The report as Markdown tables: overall, success at N candidates, per class, per scene.
    pub fn markdown(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "# lernr eval: {} scenes ({} split, seeds {}), {} backend, {:?} VL codes ({:?} patch weighting), {:?} score\n",
            self.seeds.len(),
            self.split.name(),
            match (self.seeds.first(), self.seeds.last()) {
                (Some(a), Some(b)) => format!("{a}–{b}"),
                _ => "none".into(),
            },
            self.backend,
            self.vl_mode,
            self.patch_weighting,
            self.score
        );
        let unused = if self.score == ScoreMode::Cosine {
            " (unused by the cosine score, which compares cells with the query alone: the two map rows are the \
             same query; `--score joint` or `pairwise` uses them)"
        } else {
            ""
        };
        let _ = writeln!(out, "Negatives: {}{unused}\n", self.negatives.join(", "));
        let queries: Vec<&Episode> = self
            .scenes
            .iter()
            .flat_map(|s| &s.episodes)
            .filter(|e| e.method == Method::Map)
            .collect();
        let seen = queries.iter().filter(|e| e.class_observed).count();
        let _ = writeln!(
            out,
            "{} queries (every class present in a scene, by its name); the walk saw the class in {seen} of them.\n",
            queries.len()
        );
        summary_table(&mut out, &self.overall);
        let _ = writeln!(
            out,
            "\n## The paper's six ObjectNav classes ({})\n\nLe-RNR-Map's Table 1 (Gibson, CLIP): success {PAPER_OBJECTNAV_SUCCESS}, DTS {PAPER_OBJECTNAV_DTS_M} m.\n",
            ObjectClass::OBJECTNAV.map(|c| c.phrase()).join(", ")
        );
        summary_table(&mut out, &self.objectnav);
        let _ = writeln!(
            out,
            "\n## Ambiguity: success if any of the first N candidates succeeds\n\n| method | N = 1 | N = 2 | N = 3 | N = 5 |\n|---|---:|---:|---:|---:|"
        );
        for (m, s) in self
            .overall
            .iter()
            .filter(|(m, _)| matches!(m, Method::Map | Method::MapNoNegatives))
        {
            let a = s.success_at;
            let _ = writeln!(
                out,
                "| {} | {:.3} | {:.3} | {:.3} | {:.3} |",
                m.name(),
                a[0],
                a[1],
                a[2],
                a[3]
            );
        }
        let mut classes: Vec<ObjectClass> = self.per_class.iter().map(|(_, c, _)| *c).collect();
        classes.sort();
        classes.dedup();
        let class_rows: Vec<(String, ObjectClass)> =
            classes.iter().map(|c| (c.phrase(), *c)).collect();
        breakdown_table(&mut out, "Per class", "class", &class_rows, &self.per_class);
        let scene_rows: Vec<(String, u64)> =
            self.seeds.iter().map(|s| (s.to_string(), *s)).collect();
        breakdown_table(&mut out, "Per scene", "seed", &scene_rows, &self.per_scene);
        if !self.previews.is_empty() {
            self.previews_markdown(&mut out);
        }
        out
    }
}

impl EvalReport {
    /// The path previews' section of [`EvalReport::markdown`]: shares clear of obstacles, ending near the goal,
    /// seeing the target, the bound, and a row per preview.
    fn previews_markdown(&self, out: &mut String) {
        use std::fmt::Write;
        let p = &self.previews;
        let n = p.len() as f64;
        let clean = p.iter().filter(|c| c.cells_in_obstacles == 0).count();
        let near = p.iter().filter(|c| c.end_to_goal_m < 1.0).count();
        let sees = p.iter().filter(|c| c.sees_target).count();
        let could = p.iter().filter(|c| c.best_centre_box_share >= 0.5).count();
        let _ = writeln!(
            out,
            "\n## Path previews (successful queries of the six ObjectNav classes)\n\n\
             {} previews: paths clear of true obstacles (no path cell's centre in a wall or under a piece of furniture's \
             mesh below robot height) {clean} ({:.0} %), ending within 1 m of the goal cell \
             {near} ({:.0} %), final view sees the target (it covers ≥ 50 % of the \
             image centre region, the central box of a quarter of each side) {sees} ({:.0} %), the best true view \
             at the same spot would {could} ({:.0} %); {:.1} renders and {:.1} s per preview on average.\n",
            p.len(),
            100.0 * clean as f64 / n,
            100.0 * near as f64 / n,
            100.0 * sees as f64 / n,
            100.0 * could as f64 / n,
            p.iter().map(|c| c.renders as f64).sum::<f64>() / n,
            p.iter().map(|c| c.seconds).sum::<f64>() / n,
        );
        let bounds: Vec<f64> = p.iter().filter_map(|c| c.best_end_box_share).collect();
        if bounds.len() == p.len() {
            let could = bounds.iter().filter(|&&b| b >= 0.5).count();
            let _ = writeln!(
                out,
                "The best true view from any end the path could have taken (map cells the start reaches within 1 m \
                 of the goal cell, facing each object of the class) would see the target in {could} ({:.0} %).\n",
                100.0 * could as f64 / n
            );
        }
        let _ = writeln!(out, "| seed | class | path (m) | cells in obstacles | end to goal (m) | heading (°) | pitch (°) | centre region covered | best true view | best end | middle half covered | best true view |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
        for c in p {
            let _ = writeln!(
                out,
                "| {} | {} | {:.1} | {} | {:.2} | {:.0} | {:.0} | {:.2} | {:.2} | {} | {:.2} | {:.2} |",
                c.seed,
                c.class.phrase(),
                c.path_length_m,
                c.cells_in_obstacles,
                c.end_to_goal_m,
                c.heading_deg,
                c.pitch_deg,
                c.centre_box_share,
                c.best_centre_box_share,
                c.best_end_box_share
                    .map_or_else(|| "–".to_string(), |b| format!("{b:.2}")),
                c.centre_share,
                c.best_centre_share
            );
        }
    }
}

/// A Markdown table of one summary per method: episodes, success, DTS.
fn summary_table(out: &mut String, rows: &[(Method, Summary)]) {
    use std::fmt::Write as _;
    let _ = writeln!(
        out,
        "| method | episodes | success | DTS (m) |\n|---|---:|---:|---:|"
    );
    for (m, s) in rows {
        let _ = writeln!(
            out,
            "| {} | {} | {:.3} | {:.2} |",
            m.name(),
            s.episodes,
            s.success,
            s.dts_m
        );
    }
}

/// A Markdown table of `summaries` (method, key, summary): one row per `(label, key)` of `rows`, one column
/// per method, cells "success / DTS".
fn breakdown_table<K: PartialEq>(
    out: &mut String,
    title: &str,
    key_name: &str,
    rows: &[(String, K)],
    summaries: &[(Method, K, Summary)],
) {
    use std::fmt::Write as _;
    let _ = write!(
        out,
        "\n## {title} (success / DTS m)\n\n| {key_name} | episodes |"
    );
    for m in Method::ALL {
        let _ = write!(out, " {} |", m.name());
    }
    let _ = write!(out, "\n|---|---:|");
    for _ in Method::ALL {
        let _ = write!(out, "---:|");
    }
    let _ = writeln!(out);
    for (label, key) in rows {
        let n = summaries
            .iter()
            .find(|(_, k, _)| k == key)
            .map(|x| x.2.episodes)
            .unwrap_or(0);
        let _ = write!(out, "| {label} | {n} |");
        for m in Method::ALL {
            if let Some((_, _, s)) = summaries.iter().find(|(mm, k, _)| *mm == m && k == key) {
                let _ = write!(out, " {:.2} / {:.2} |", s.success, s.dts_m);
            }
        }
        let _ = writeln!(out);
    }
}
