//! A reader for Quake-2 MD2 models (id Software's format, as UFO:AI ships its objects): the first animation
//! frame's vertices (bytes × the frame's scale + translate), the texture coordinates and triangles, painted with
//! one skin image. Every offset and count of the header is checked against the file's length before it is
//! used, so a truncated or damaged file is an error, never a panic or a huge allocation.
//!
//! Quake's axes are x forward, y left, z up; lernr's models face +z with y up: (x, y, z) → (y, z, x) (a proper
//! rotation: the model's front becomes +z). Units are the file's;
//! [`crate::sim::sources::ufoai`] gives them a scale.

use std::path::Path;

use super::model_error;
use crate::core::error::{Error, Result};
use crate::sim::mesh::{Material, Mesh, TextureCache, DEFAULT_DIFFUSE};

const IDENT: &[u8; 4] = b"IDP2";
const VERSION: i32 = 8;
const HEADER_BYTES: usize = 68;
/// Limits well above any real model (Quake 2's own are 2,048 vertices and 4,096 triangles).
const MAX_VERTICES: usize = 1 << 16;
const MAX_TRIANGLES: usize = 1 << 17;

/// An MD2 model's first frame, in the file's units and axes (z up).
#[derive(Debug, Clone)]
pub struct Md2 {
    pub positions: Vec<[f32; 3]>,
    /// Texture coordinates in pixels of the skin.
    pub st: Vec<[i16; 2]>,
    /// Vertex and texture-coordinate indices of each triangle.
    pub triangles: Vec<([u16; 3], [u16; 3])>,
    pub skin_size_px: [u32; 2],
    /// Skin names as stored (64-byte strings).
    pub skins: Vec<String>,
}

fn i32_at(bytes: &[u8], at: usize) -> i32 {
    i32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

fn f32_at(bytes: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

/// Parses an MD2 file's bytes; `path` names it in errors.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<Md2> {
    let bad = |msg: String| model_error(path, format!("not a readable MD2 model: {msg}"));
    if bytes.len() < HEADER_BYTES {
        return Err(bad(format!(
            "{} bytes, shorter than the header",
            bytes.len()
        )));
    }
    if &bytes[..4] != IDENT || i32_at(bytes, 4) != VERSION {
        return Err(bad("no IDP2 version 8 header".into()));
    }
    let h: Vec<i32> = (0..15).map(|i| i32_at(bytes, 8 + 4 * i)).collect();
    let [skin_w, skin_h, frame_size, n_skins, n_vertices, n_st, n_tris, _n_gl, n_frames, ofs_skins, ofs_st, ofs_tris, ofs_frames, _ofs_gl, _ofs_end] =
        h[..]
    else {
        unreachable!("15 header fields")
    };
    let count = |v: i32, what: &str, max: usize| -> Result<usize> {
        usize::try_from(v)
            .ok()
            .filter(|&n| n <= max)
            .ok_or_else(|| bad(format!("{what} count {v} out of range")))
    };
    let n_vertices = count(n_vertices, "vertex", MAX_VERTICES)?;
    let n_st = count(n_st, "texture coordinate", MAX_VERTICES)?;
    let n_tris = count(n_tris, "triangle", MAX_TRIANGLES)?;
    let n_skins = count(n_skins, "skin", 256)?;
    if n_frames < 1 {
        return Err(bad("no frame".into()));
    }
    let span = |ofs: i32, len: usize, what: &str| -> Result<usize> {
        let start = usize::try_from(ofs).map_err(|_| bad(format!("negative {what} offset")))?;
        match start.checked_add(len) {
            Some(end) if end <= bytes.len() => Ok(start),
            _ => Err(bad(format!(
                "the {what} run past the end of the file ({} bytes)",
                bytes.len()
            ))),
        }
    };
    let frame_bytes = 40 + 4 * n_vertices;
    if usize::try_from(frame_size).ok() < Some(frame_bytes) {
        return Err(bad(format!(
            "frame size {frame_size} < {frame_bytes} for {n_vertices} vertices"
        )));
    }
    let skins_at = span(ofs_skins, 64 * n_skins, "skins")?;
    let st_at = span(ofs_st, 4 * n_st, "texture coordinates")?;
    let tris_at = span(ofs_tris, 12 * n_tris, "triangles")?;
    let frame_at = span(ofs_frames, frame_bytes, "first frame")?;

    let skins = (0..n_skins)
        .map(|i| {
            let raw = &bytes[skins_at + 64 * i..skins_at + 64 * (i + 1)];
            let end = raw.iter().position(|&b| b == 0).unwrap_or(64);
            raw[..end].iter().map(|&b| b as char).collect()
        })
        .collect();
    let st = (0..n_st)
        .map(|i| {
            let a = st_at + 4 * i;
            [
                i16::from_le_bytes([bytes[a], bytes[a + 1]]),
                i16::from_le_bytes([bytes[a + 2], bytes[a + 3]]),
            ]
        })
        .collect();
    let u16_at = |a: usize| u16::from_le_bytes([bytes[a], bytes[a + 1]]);
    let mut triangles = Vec::with_capacity(n_tris);
    for i in 0..n_tris {
        let a = tris_at + 12 * i;
        let v = [u16_at(a), u16_at(a + 2), u16_at(a + 4)];
        let t = [u16_at(a + 6), u16_at(a + 8), u16_at(a + 10)];
        if v.iter().any(|&k| k as usize >= n_vertices)
            || t.iter().any(|&k| k as usize >= n_st.max(1))
        {
            return Err(bad(format!("triangle {i} indexes past the vertices")));
        }
        triangles.push((v, t));
    }
    let scale = [
        f32_at(bytes, frame_at),
        f32_at(bytes, frame_at + 4),
        f32_at(bytes, frame_at + 8),
    ];
    let translate = [
        f32_at(bytes, frame_at + 12),
        f32_at(bytes, frame_at + 16),
        f32_at(bytes, frame_at + 20),
    ];
    if scale.iter().chain(&translate).any(|v| !v.is_finite()) {
        return Err(bad("the frame's scale or translation is not finite".into()));
    }
    let positions = (0..n_vertices)
        .map(|i| {
            let a = frame_at + 40 + 4 * i;
            [
                bytes[a] as f32 * scale[0] + translate[0],
                bytes[a + 1] as f32 * scale[1] + translate[1],
                bytes[a + 2] as f32 * scale[2] + translate[2],
            ]
        })
        .collect();
    Ok(Md2 {
        positions,
        st,
        triangles,
        skin_size_px: [skin_w.max(1) as u32, skin_h.max(1) as u32],
        skins,
    })
}

/// Loads an MD2 file as a lernr mesh (y up, the file's units), painted with `skin` (`None` or unreadable:
/// grey, logged). Triangles are unrolled (three vertices each), since MD2 indexes positions and texture
/// coordinates separately.
pub fn load_mesh(path: &Path, skin: Option<&Path>, textures: &mut TextureCache) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let md2 = parse(path, &bytes)?;
    let texture = skin.and_then(|p| match textures.get(p) {
        Ok(t) => Some(t),
        Err(e) => {
            tracing::warn!("{e}; using grey");
            None
        }
    });
    let mut mesh = Mesh::default();
    mesh.materials.push(Material {
        diffuse: DEFAULT_DIFFUSE,
        texture,
    });
    let [w, h] = md2.skin_size_px;
    for (v, t) in &md2.triangles {
        let base = mesh.positions.len() as u32;
        for k in 0..3 {
            let p = md2.positions[v[k] as usize];
            mesh.positions.push([p[1], p[2], p[0]]);
            let st = md2.st.get(t[k] as usize).copied().unwrap_or([0, 0]);
            mesh.uvs
                .push([st[0] as f32 / w as f32, 1.0 - st[1] as f32 / h as f32]);
        }
        mesh.triangles.push([base, base + 1, base + 2]);
        mesh.triangle_material.push(0);
    }
    if mesh.triangles.is_empty() {
        return Err(model_error(path, "the MD2 model has no triangles"));
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-triangle MD2 file written by hand.
    pub(crate) fn tiny_md2() -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(IDENT);
        let (n_st, n_tris, n_vertices) = (3i32, 1i32, 3i32);
        let ofs_skins = HEADER_BYTES as i32;
        let ofs_st = ofs_skins + 64;
        let ofs_tris = ofs_st + 4 * n_st;
        let ofs_frames = ofs_tris + 12 * n_tris;
        let frame_size = 40 + 4 * n_vertices;
        let ofs_end = ofs_frames + frame_size;
        for v in [
            VERSION, 16, 16, frame_size, 1, n_vertices, n_st, n_tris, 0, 1, ofs_skins, ofs_st,
            ofs_tris, ofs_frames, ofs_end, ofs_end,
        ] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        let mut skin = b"skin.png".to_vec();
        skin.resize(64, 0);
        b.extend_from_slice(&skin);
        for st in [[0i16, 0], [16, 0], [0, 16]] {
            b.extend_from_slice(&st[0].to_le_bytes());
            b.extend_from_slice(&st[1].to_le_bytes());
        }
        for i in [0u16, 1, 2, 0, 1, 2] {
            b.extend_from_slice(&i.to_le_bytes());
        }
        for f in [0.5f32, 0.5, 0.25, 1.0, 0.0, 0.0] {
            b.extend_from_slice(&f.to_le_bytes());
        }
        b.extend_from_slice(&[0u8; 16]);
        for v in [[0u8, 0, 0, 0], [2, 0, 0, 0], [0, 0, 4, 0]] {
            b.extend_from_slice(&v);
        }
        b
    }

    #[test]
    fn a_hand_written_model_reads_back_and_damage_is_refused() {
        let bytes = tiny_md2();
        let md2 = parse(Path::new("t.md2"), &bytes).unwrap();
        assert_eq!(
            md2.positions,
            vec![[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 0.0, 1.0]]
        );
        assert_eq!(md2.skins, vec!["skin.png".to_string()]);
        assert_eq!(md2.triangles.len(), 1);
        for cut in [0, 10, 67, 100, bytes.len() - 1] {
            let err = parse(Path::new("t.md2"), &bytes[..cut])
                .unwrap_err()
                .to_string();
            assert!(err.contains("t.md2") && err.contains("MD2"), "{err}");
        }
        let mut huge = bytes.clone();
        huge[24..28].copy_from_slice(&i32::MAX.to_le_bytes()); // vertex count
        assert!(parse(Path::new("t.md2"), &huge)
            .unwrap_err()
            .to_string()
            .contains("out of range"));
        let mut bad_index = bytes.clone();
        let tris = 68 + 64 + 12;
        bad_index[tris..tris + 2].copy_from_slice(&9u16.to_le_bytes());
        assert!(parse(Path::new("t.md2"), &bad_index).is_err());
    }
}
