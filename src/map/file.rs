//! The map file: safetensors with documented tensors and JSON metadata.
//!
//! Tensors (S = grid size, C = latent size, N = fused frames):
//! * `rnr` f32 `[C, S, S]`, index `[c, r, q]` (row ↔ x, column ↔ z): mean unit-norm RNR latent per cell;
//! * `rnr_count` u32 `[S, S]`: pixel latents fused per cell (0 = never observed);
//! * `nav_point_count`, `nav_floor_count`, `nav_obstacle_count` u32 `[S, S]`: full-resolution depth points per
//!   cell, of them at floor level, of them between floor and robot height;
//! * `nav_height_min`, `nav_height_max` f32 `[S, S]`: lowest / highest point height (map-frame y, metres;
//!   0 where `nav_point_count` is 0);
//! * `nav_obstacle_top` f32 `[S, S]`: highest point between floor level and robot height (map-frame y, metres;
//!   −∞ where there is none). Optional on reading: maps written before it existed load with all −∞;
//! * `nav_obstacle_bottom` f32 `[S, S]`: lowest point between floor level and robot height (map-frame y,
//!   metres; +∞ where there is none). Optional on reading: maps written before it existed load with all −∞
//!   (every obstacle reaches down to the floor);
//! * `colour_mean` f32 `[3, S, S]` and `colour_count` u32 `[S, S]`: mean sRGB colour in [0, 1] of the depth points
//!   below robot height per cell, and how many were averaged (the floor plan in colour, for viewers). Optional on
//!   reading: maps written before them load without colours;
//! * `frame_poses` f64 `[N, 4, 4]`: `camera_to_map` of every fused frame;
//! * `vl` f32 `[D, S, S]` and `vl_count` u32 `[S, S]` (maps built with a vision-language model): mean unit-norm
//!   vision-language embedding per cell and the samples fused into it;
//! * `vl_weight` f32 `[S, S]` (confidence-weighted channels): the patch weights fused into each cell, so frames
//!   can be added later (`lernr build --extend`). Optional on reading.
//!
//! Metadata key `lernr` holds JSON: `format` (`lernr-map/1`), `grid`, `latent_dim`, `map_to_world` (16
//! row-major numbers), `nav` (height bands), `rnr_weights` (path, sha256, variant), `fusion` (`mean` or
//! `rnr-compat`), `vl` (`mode` global/dense, the model's `identity` and the patches' `weighting`, `uniform` or
//! `confidence`; absent: uniform), `frames`, `created_by`, `world_up` (`up`, and the `estimate` of `--up auto`;
//! absent: +y), `encoder_framing` (`stretch` or `center-crop`; absent: stretch).

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use super::fusion::{
    CellColours, EncoderFraming, FusionMode, HeightConfig, HeightStats, LatentMap, VlChannels,
    VlMode, WorldUp,
};
use crate::core::error::{Error, Result};
use crate::core::geometry::pose::{pose_from_row_major, pose_to_row_major, Pose};
use crate::core::geometry::GridSpec;
use crate::models::WeightsInfo;
use crate::vl::{PatchWeighting, VlIdentity};

/// The format tag of map files.
pub const MAP_FORMAT: &str = "lernr-map/1";
const META_KEY: &str = "lernr";

#[derive(Debug, Serialize, Deserialize)]
struct MapMeta {
    format: String,
    grid: GridSpec,
    latent_dim: usize,
    map_to_world: Vec<f64>,
    nav: HeightConfig,
    rnr_weights: Option<WeightsInfo>,
    fusion: FusionMode,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    vl: Option<VlMeta>,
    frames: usize,
    created_by: String,
    /// World up of the trajectory, and what `--up auto` found; absent in maps written before it was recorded: +y.
    #[serde(default, skip_serializing_if = "is_y_up")]
    world_up: WorldUp,
    /// Absent in maps written before it was recorded: stretch (the only framing then).
    #[serde(default)]
    encoder_framing: EncoderFraming,
}

fn is_y_up(up: &WorldUp) -> bool {
    *up == WorldUp::default()
}

#[derive(Debug, Serialize, Deserialize)]
struct VlMeta {
    mode: VlMode,
    identity: VlIdentity,
    /// Absent in maps written before it was recorded: uniform.
    #[serde(default)]
    weighting: PatchWeighting,
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
fn u32_bytes(v: &[u32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes a map atomically.
pub fn save_map(map: &LatentMap, path: impl AsRef<Path>) -> Result<()> {
    let path = path.as_ref();
    let bytes = map_to_bytes(map, path)?;
    crate::core::fsutil::write_atomic(path, &bytes)
}

/// The bytes of a map file (errors name `path`, the file they are meant for).
pub(crate) fn map_to_bytes(map: &LatentMap, path: &Path) -> Result<Vec<u8>> {
    let s = map.grid.size_cells;
    let meta = MapMeta {
        format: MAP_FORMAT.into(),
        grid: map.grid,
        latent_dim: map.latent_dim,
        map_to_world: pose_to_row_major(&map.map_to_world).to_vec(),
        nav: map.height_config,
        rnr_weights: map.rnr_weights.clone(),
        fusion: map.fusion,
        vl: map.vl.as_ref().map(|v| VlMeta {
            mode: v.mode,
            identity: v.identity.clone(),
            weighting: v.weighting,
        }),
        frames: map.frame_poses.len(),
        created_by: format!("lernr {}", env!("CARGO_PKG_VERSION")),
        world_up: map.world_up,
        encoder_framing: map.encoder_framing,
    };
    let poses: Vec<u8> = map
        .frame_poses
        .iter()
        .flat_map(|p| {
            pose_to_row_major(p)
                .into_iter()
                .flat_map(|v| v.to_le_bytes())
        })
        .collect();
    let mut buffers: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
        (
            "rnr",
            Dtype::F32,
            vec![map.latent_dim, s, s],
            f32_bytes(&map.rnr),
        ),
        (
            "rnr_count",
            Dtype::U32,
            vec![s, s],
            u32_bytes(&map.rnr_count),
        ),
        (
            "nav_point_count",
            Dtype::U32,
            vec![s, s],
            u32_bytes(&map.heights.point_count),
        ),
        (
            "nav_floor_count",
            Dtype::U32,
            vec![s, s],
            u32_bytes(&map.heights.floor_count),
        ),
        (
            "nav_obstacle_count",
            Dtype::U32,
            vec![s, s],
            u32_bytes(&map.heights.obstacle_count),
        ),
        (
            "nav_height_min",
            Dtype::F32,
            vec![s, s],
            f32_bytes(&map.heights.height_min_m),
        ),
        (
            "nav_height_max",
            Dtype::F32,
            vec![s, s],
            f32_bytes(&map.heights.height_max_m),
        ),
        (
            "nav_obstacle_top",
            Dtype::F32,
            vec![s, s],
            f32_bytes(&map.heights.obstacle_top_m),
        ),
        (
            "nav_obstacle_bottom",
            Dtype::F32,
            vec![s, s],
            f32_bytes(&map.heights.obstacle_bottom_m),
        ),
        (
            "frame_poses",
            Dtype::F64,
            vec![map.frame_poses.len(), 4, 4],
            poses,
        ),
    ];
    if let Some(colours) = &map.colours {
        buffers.push((
            "colour_mean",
            Dtype::F32,
            vec![3, s, s],
            f32_bytes(&colours.mean_rgb),
        ));
        buffers.push((
            "colour_count",
            Dtype::U32,
            vec![s, s],
            u32_bytes(&colours.count),
        ));
    }
    if let Some(vl) = &map.vl {
        buffers.push(("vl", Dtype::F32, vec![vl.dim(), s, s], f32_bytes(&vl.data)));
        buffers.push(("vl_count", Dtype::U32, vec![s, s], u32_bytes(&vl.count)));
        if !vl.weight_sum.is_empty() {
            buffers.push((
                "vl_weight",
                Dtype::F32,
                vec![s, s],
                f32_bytes(&vl.weight_sum),
            ));
        }
    }
    let bad = |msg: String| Error::MapFile {
        path: path.into(),
        msg,
    };
    let views = buffers
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            TensorView::new(*dtype, shape.clone(), bytes)
                .map(|v| (name.to_string(), v))
                .map_err(|e| bad(format!("tensor {name}: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut md = HashMap::new();
    md.insert(
        META_KEY.to_string(),
        serde_json::to_string(&meta).map_err(|e| bad(e.to_string()))?,
    );
    safetensors::serialize(views, Some(md)).map_err(|e| bad(e.to_string()))
}

fn read_tensor<'a>(
    st: &'a SafeTensors,
    path: &Path,
    name: &str,
    dtype: Dtype,
    shape: &[usize],
) -> Result<&'a [u8]> {
    let bad = |msg: String| Error::MapFile {
        path: path.into(),
        msg,
    };
    let t = st
        .tensor(name)
        .map_err(|_| bad(format!("tensor '{name}' is missing")))?;
    if t.dtype() != dtype {
        return Err(bad(format!(
            "tensor '{name}' is {:?}, expected {dtype:?}",
            t.dtype()
        )));
    }
    if t.shape() != shape {
        return Err(bad(format!(
            "tensor '{name}' has shape {:?}, expected {shape:?}",
            t.shape()
        )));
    }
    Ok(t.data())
}

fn to_f32(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}
fn to_u32(b: &[u8]) -> Vec<u32> {
    b.chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// Loads and validates a map file: format version, metadata, every tensor's dtype and shape.
pub fn load_map(path: impl AsRef<Path>) -> Result<LatentMap> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    read_map_bytes(path, &bytes)
}

/// Parses and validates the bytes of a map file (errors name `path`, the file they came from).
pub(crate) fn read_map_bytes(path: &Path, bytes: &[u8]) -> Result<LatentMap> {
    let bad = |msg: String| Error::MapFile {
        path: path.into(),
        msg,
    };
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| bad(format!("not a readable safetensors file (truncated?): {e}")))?;
    let meta_text = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get(META_KEY))
        .ok_or_else(|| bad("no lernr metadata: not a lernr map".into()))?;
    let meta: MapMeta =
        serde_json::from_str(meta_text).map_err(|e| bad(format!("metadata: {e}")))?;
    if meta.format != MAP_FORMAT {
        return Err(bad(format!(
            "format is '{}', this lernr reads '{MAP_FORMAT}'",
            meta.format
        )));
    }
    meta.grid.validate().map_err(|e| bad(e.to_string()))?;
    let map_to_world: Pose =
        pose_from_row_major(&meta.map_to_world).map_err(|e| bad(format!("map_to_world: {e}")))?;
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| bad(format!("cannot read tensors (truncated?): {e}")))?;
    let s = meta.grid.size_cells;
    let ss = [s, s];
    let rnr = to_f32(read_tensor(
        &st,
        path,
        "rnr",
        Dtype::F32,
        &[meta.latent_dim, s, s],
    )?);
    let rnr_count = to_u32(read_tensor(&st, path, "rnr_count", Dtype::U32, &ss)?);
    let nav = HeightStats {
        point_count: to_u32(read_tensor(&st, path, "nav_point_count", Dtype::U32, &ss)?),
        floor_count: to_u32(read_tensor(&st, path, "nav_floor_count", Dtype::U32, &ss)?),
        obstacle_count: to_u32(read_tensor(
            &st,
            path,
            "nav_obstacle_count",
            Dtype::U32,
            &ss,
        )?),
        height_min_m: to_f32(read_tensor(&st, path, "nav_height_min", Dtype::F32, &ss)?),
        height_max_m: to_f32(read_tensor(&st, path, "nav_height_max", Dtype::F32, &ss)?),
        obstacle_top_m: if st.names().contains(&"nav_obstacle_top") {
            to_f32(read_tensor(&st, path, "nav_obstacle_top", Dtype::F32, &ss)?)
        } else {
            vec![f32::NEG_INFINITY; s * s]
        },
        obstacle_bottom_m: if st.names().contains(&"nav_obstacle_bottom") {
            to_f32(read_tensor(
                &st,
                path,
                "nav_obstacle_bottom",
                Dtype::F32,
                &ss,
            )?)
        } else {
            vec![f32::NEG_INFINITY; s * s]
        },
    };
    let pose_bytes = read_tensor(&st, path, "frame_poses", Dtype::F64, &[meta.frames, 4, 4])?;
    let values: Vec<f64> = pose_bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk")))
        .collect();
    let frame_poses = values
        .chunks_exact(16)
        .enumerate()
        .map(|(i, v)| pose_from_row_major(v).map_err(|e| bad(format!("frame_poses[{i}]: {e}"))))
        .collect::<Result<Vec<_>>>()?;
    let vl = match meta.vl {
        Some(v) => Some(VlChannels {
            data: to_f32(read_tensor(
                &st,
                path,
                "vl",
                Dtype::F32,
                &[v.identity.dim, s, s],
            )?),
            count: to_u32(read_tensor(&st, path, "vl_count", Dtype::U32, &ss)?),
            weight_sum: if st.names().contains(&"vl_weight") {
                to_f32(read_tensor(&st, path, "vl_weight", Dtype::F32, &ss)?)
            } else {
                Vec::new()
            },
            mode: v.mode,
            identity: v.identity,
            weighting: v.weighting,
        }),
        None => None,
    };
    let names = st.names();
    let colours = match (names.contains(&"colour_mean"), names.contains(&"colour_count")) {
        (true, true) => Some(CellColours {
            mean_rgb: to_f32(read_tensor(&st, path, "colour_mean", Dtype::F32, &[3, s, s])?),
            count: to_u32(read_tensor(&st, path, "colour_count", Dtype::U32, &ss)?),
        }),
        (false, false) => None,
        (mean, _) => {
            return Err(bad(format!(
                "tensor '{}' is missing (a map with cell colours has both colour_mean and colour_count)",
                if mean { "colour_count" } else { "colour_mean" }
            )))
        }
    };
    Ok(LatentMap {
        vl,
        colours,
        grid: meta.grid,
        latent_dim: meta.latent_dim,
        rnr,
        rnr_count,
        heights: nav,
        height_config: meta.nav,
        map_to_world,
        frame_poses,
        rnr_weights: meta.rnr_weights,
        fusion: meta.fusion,
        world_up: meta.world_up,
        encoder_framing: meta.encoder_framing,
    })
}
