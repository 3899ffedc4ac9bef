//! A CPU z-buffer rasterizer: perspective-correct textures, Lambert-style shading baked per triangle, planar
//! metric depth and an instance-id image, with lernr's pinhole convention (pixel (u, v) samples the ray
//! `((u - cx)/fx, -(v - cy)/fy, -1)`, the same rays the map builder back-projects).

use std::sync::Arc;

use nalgebra::{Matrix4, Vector3};
use rayon::prelude::*;

use crate::core::geometry::{Intrinsics, Pose};

use super::mesh::Mesh;

/// Near clipping distance, metres.
pub(crate) const NEAR_M: f32 = 0.02;
/// Instance ids of the building; furniture uses 1, 2, … in placement order.
pub const ID_FLOOR: u16 = 65533;
pub const ID_CEILING: u16 = 65534;
pub const ID_WALL: u16 = 65535;
/// Instance id where nothing was hit.
pub const ID_NONE: u16 = 0;

/// Direction towards the light (world), for shading.
const LIGHT_DIR: [f32; 3] = [0.33, 0.85, 0.41];
const AMBIENT: f32 = 0.55;

/// One mesh placed in the world.
#[derive(Debug, Clone)]
pub struct Instance {
    pub id: u16,
    pub mesh: Arc<Mesh>,
    /// Row-major 3 × 4 `world_from_model`.
    pub world_from_model: [[f32; 4]; 3],
    /// World axis-aligned bounds.
    pub bounds_min: [f32; 3],
    pub bounds_max: [f32; 3],
    /// Brightness of each triangle (Lambert on its world normal, two-sided, plus ambient).
    pub triangle_shade: Vec<f32>,
}

impl Instance {
    /// Places `mesh` rotated by `yaw_rad` about +y (front +z → (sin, 0, cos)) and translated.
    pub fn new(id: u16, mesh: Arc<Mesh>, yaw_rad: f64, translation: [f64; 3]) -> Self {
        Self::stretched(id, mesh, [1.0; 3], yaw_rad, translation)
    }

    /// Like [`Instance::new`], with the mesh first scaled by `scale` along its own x, y, z axes (about its
    /// origin; 1 keeps a size). With `[1, 1, 1]` the transform is exactly [`Instance::new`]'s.
    pub fn stretched(
        id: u16,
        mesh: Arc<Mesh>,
        scale: [f64; 3],
        yaw_rad: f64,
        translation: [f64; 3],
    ) -> Self {
        let (s, c) = (yaw_rad.sin() as f32, yaw_rad.cos() as f32);
        let t = [
            translation[0] as f32,
            translation[1] as f32,
            translation[2] as f32,
        ];
        let [kx, ky, kz] = [scale[0] as f32, scale[1] as f32, scale[2] as f32];
        let m = [
            [c * kx, 0.0, s * kz, t[0]],
            [0.0, ky, 0.0, t[1]],
            [-s * kx, 0.0, c * kz, t[2]],
        ];
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in &mesh.positions {
            let w = affine(&m, p);
            for k in 0..3 {
                lo[k] = lo[k].min(w[k]);
                hi[k] = hi[k].max(w[k]);
            }
        }
        let l = {
            let n = (LIGHT_DIR[0].powi(2) + LIGHT_DIR[1].powi(2) + LIGHT_DIR[2].powi(2)).sqrt();
            [LIGHT_DIR[0] / n, LIGHT_DIR[1] / n, LIGHT_DIR[2] / n]
        };
        let triangle_shade = mesh
            .triangles
            .iter()
            .map(|t| {
                let (a, b, cc) = (
                    affine(&m, &mesh.positions[t[0] as usize]),
                    affine(&m, &mesh.positions[t[1] as usize]),
                    affine(&m, &mesh.positions[t[2] as usize]),
                );
                let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let e2 = [cc[0] - a[0], cc[1] - a[1], cc[2] - a[2]];
                let n = [
                    e1[1] * e2[2] - e1[2] * e2[1],
                    e1[2] * e2[0] - e1[0] * e2[2],
                    e1[0] * e2[1] - e1[1] * e2[0],
                ];
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if len < 1e-20 {
                    return AMBIENT;
                }
                let d = (n[0] * l[0] + n[1] * l[1] + n[2] * l[2]).abs() / len;
                AMBIENT + (1.0 - AMBIENT) * d
            })
            .collect();
        Instance {
            id,
            mesh,
            world_from_model: m,
            bounds_min: lo,
            bounds_max: hi,
            triangle_shade,
        }
    }

    /// Whether the mesh stands over the floor point `(x, z)` (world, metres) below `below_m`: some triangle
    /// with a vertex lower than `below_m` covers the point seen from above. This is the object's true
    /// footprint at that height, tighter than its box (a corner sofa's box holds the empty floor inside its
    /// L; a table's top covers the floor under it).
    pub fn covers_floor_point(&self, x: f64, z: f64, below_m: f64) -> bool {
        let (x, z) = (x as f32, z as f32);
        if x < self.bounds_min[0]
            || x > self.bounds_max[0]
            || z < self.bounds_min[2]
            || z > self.bounds_max[2]
            || self.bounds_min[1] >= below_m as f32
        {
            return false;
        }
        self.mesh.triangles.iter().any(|t| {
            let [a, b, c] =
                t.map(|i| affine(&self.world_from_model, &self.mesh.positions[i as usize]));
            if a[1].min(b[1]).min(c[1]) >= below_m as f32 {
                return false;
            }
            // Signed areas of the point against each edge in the (x, z) plane: inside when none differ in sign.
            let side =
                |p: [f32; 3], q: [f32; 3]| (q[0] - p[0]) * (z - p[2]) - (q[2] - p[2]) * (x - p[0]);
            let (d0, d1, d2) = (side(a, b), side(b, c), side(c, a));
            let area = (b[0] - a[0]) * (c[2] - a[2]) - (b[2] - a[2]) * (c[0] - a[0]);
            area.abs() > 1e-9
                && !((d0 < 0.0 || d1 < 0.0 || d2 < 0.0) && (d0 > 0.0 || d1 > 0.0 || d2 > 0.0))
        })
    }
}

/// `m · (p, 1)` for a row-major 3 × 4 affine transform `m`.
fn affine(m: &[[f32; 4]; 3], p: &[f32; 3]) -> [f32; 3] {
    std::array::from_fn(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3])
}

/// Everything the camera can see.
#[derive(Debug, Clone, Default)]
pub struct World {
    pub instances: Vec<Instance>,
}

impl World {
    pub fn triangle_count(&self) -> usize {
        self.instances.iter().map(|i| i.mesh.triangles.len()).sum()
    }

    /// The instance with this id (furniture: [`crate::sim::layout::PlacedObject::instance_id`]).
    pub fn instance(&self, id: u16) -> Option<&Instance> {
        self.instances.iter().find(|i| i.id == id)
    }
}

/// One rendered view.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedFrame {
    pub width: usize,
    pub height: usize,
    /// Row-major RGB in [0, 1].
    pub rgb: Vec<[f32; 3]>,
    /// Planar depth along the view axis, metres; 0 where nothing was hit or beyond the depth range.
    pub depth_m: Vec<f32>,
    /// Instance id per pixel ([`ID_NONE`] where nothing was hit, also beyond the depth range).
    pub instance: Vec<u16>,
}

#[derive(Clone, Copy)]
struct ClipVertex {
    /// Camera frame, looking along -z.
    p: [f32; 3],
    uv: [f32; 2],
}

#[derive(Clone, Copy)]
struct ScreenVertex {
    x: f32,
    y: f32,
    inv_d: f32,
    u_over_d: f32,
    v_over_d: f32,
}

struct Target<'a> {
    width: usize,
    height: usize,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    depth: &'a mut [f32],
    rgb: &'a mut [[f32; 3]],
    instance: &'a mut [u16],
}

impl Target<'_> {
    fn project(&self, v: &ClipVertex) -> ScreenVertex {
        let d = -v.p[2];
        let inv_d = 1.0 / d;
        ScreenVertex {
            x: self.cx + self.fx * v.p[0] * inv_d,
            y: self.cy - self.fy * v.p[1] * inv_d,
            inv_d,
            u_over_d: v.uv[0] * inv_d,
            v_over_d: v.uv[1] * inv_d,
        }
    }

    /// Fills one screen triangle. Vertices are snapped to 1/256 pixel and edge functions evaluated exactly in
    /// integers with a tie rule, so triangles sharing an edge leave no cracks and never both cover a pixel.
    #[inline]
    fn triangle(
        &mut self,
        mut s: [ScreenVertex; 3],
        id: u16,
        shade: f32,
        material: &super::mesh::Material,
    ) {
        const SUB: f32 = 256.0;
        let limit = 1.0e7f32;
        if s.iter().any(|v| !(v.x.abs() < limit && v.y.abs() < limit)) {
            return;
        }
        let fixed = |v: &ScreenVertex| ((v.x * SUB).round() as i64, (v.y * SUB).round() as i64);
        let mut p = [fixed(&s[0]), fixed(&s[1]), fixed(&s[2])];
        let orient = |a: (i64, i64), b: (i64, i64), c: (i64, i64)| {
            (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)
        };
        let mut area = orient(p[0], p[1], p[2]);
        if area == 0 {
            return;
        }
        if area < 0 {
            p.swap(1, 2);
            s.swap(1, 2);
            area = -area;
        }
        let min_x = (p[0].0.min(p[1].0).min(p[2].0) as f32 / SUB)
            .ceil()
            .max(0.0);
        let max_x = (p[0].0.max(p[1].0).max(p[2].0) as f32 / SUB)
            .floor()
            .min(self.width as f32 - 1.0);
        let min_y = (p[0].1.min(p[1].1).min(p[2].1) as f32 / SUB)
            .ceil()
            .max(0.0);
        let max_y = (p[0].1.max(p[1].1).max(p[2].1) as f32 / SUB)
            .floor()
            .min(self.height as f32 - 1.0);
        if min_x > max_x || min_y > max_y {
            return;
        }
        let (x0, x1, y0, y1) = (
            min_x as usize,
            max_x as usize,
            min_y as usize,
            max_y as usize,
        );
        // Edge (a -> b): value at q, its steps per pixel in x and y, and the tie bias (a pixel exactly on an
        // edge belongs to the triangle that owns the edge's direction).
        let sub = SUB as i64;
        let edge = |a: (i64, i64), b: (i64, i64)| {
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let at = |qx: i64, qy: i64| dx * (qy - a.1) - dy * (qx - a.0);
            let owner = dy < 0 || (dy == 0 && dx > 0);
            (
                at(x0 as i64 * sub, y0 as i64 * sub),
                -dy * sub,
                dx * sub,
                if owner { 0 } else { -1 },
            )
        };
        let e0 = edge(p[1], p[2]);
        let e1 = edge(p[2], p[0]);
        let e2 = edge(p[0], p[1]);
        let inv_area = 1.0 / area as f32;
        let diffuse = material.diffuse;
        let texture = material.texture.as_deref();
        let (mut r0, mut r1, mut r2) = (e0.0, e1.0, e2.0);
        for py in y0..=y1 {
            let row = py * self.width;
            let (mut w0, mut w1, mut w2) = (r0, r1, r2);
            for px in x0..=x1 {
                if w0 + e0.3 >= 0 && w1 + e1.3 >= 0 && w2 + e2.3 >= 0 {
                    let (l0, l1, l2) = (
                        w0 as f32 * inv_area,
                        w1 as f32 * inv_area,
                        w2 as f32 * inv_area,
                    );
                    let inv_d = l0 * s[0].inv_d + l1 * s[1].inv_d + l2 * s[2].inv_d;
                    let d = 1.0 / inv_d;
                    let i = row + px;
                    if d < self.depth[i] && d > 0.0 {
                        self.depth[i] = d;
                        self.instance[i] = id;
                        let colour = match texture {
                            Some(t) => {
                                let u =
                                    (l0 * s[0].u_over_d + l1 * s[1].u_over_d + l2 * s[2].u_over_d)
                                        * d;
                                let v =
                                    (l0 * s[0].v_over_d + l1 * s[1].v_over_d + l2 * s[2].v_over_d)
                                        * d;
                                t.sample(u, v)
                            }
                            None => diffuse,
                        };
                        self.rgb[i] = [colour[0] * shade, colour[1] * shade, colour[2] * shade];
                    }
                }
                w0 += e0.1;
                w1 += e1.1;
                w2 += e2.1;
            }
            r0 += e0.2;
            r1 += e1.2;
            r2 += e2.2;
        }
    }
}

/// Clips a camera-frame triangle to `depth >= NEAR_M`; returns 0, 3 or 4 vertices.
fn clip_near(tri: [ClipVertex; 3], out: &mut [ClipVertex; 4]) -> usize {
    let inside = |v: &ClipVertex| -v.p[2] >= NEAR_M;
    let mut n = 0;
    for k in 0..3 {
        let a = tri[k];
        let b = tri[(k + 1) % 3];
        let (ia, ib) = (inside(&a), inside(&b));
        if ia {
            out[n] = a;
            n += 1;
        }
        if ia != ib {
            let da = -a.p[2] - NEAR_M;
            let db = -b.p[2] - NEAR_M;
            let t = da / (da - db);
            let lerp = |x: f32, y: f32| x + (y - x) * t;
            out[n] = ClipVertex {
                p: [
                    lerp(a.p[0], b.p[0]),
                    lerp(a.p[1], b.p[1]),
                    lerp(a.p[2], b.p[2]),
                ],
                uv: [lerp(a.uv[0], b.uv[0]), lerp(a.uv[1], b.uv[1])],
            };
            n += 1;
        }
    }
    n
}

/// Renders one view. `camera_to_world` follows lernr's convention (x right, y up, looking along -z); depth
/// beyond `max_depth_m` is reported as 0 (no reading) with instance [`ID_NONE`], its colour is kept.
pub fn render(
    world: &World,
    camera_to_world: &Pose,
    intrinsics: &Intrinsics,
    max_depth_m: f32,
) -> RenderedFrame {
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let mut depth = vec![f32::INFINITY; w * h];
    let mut rgb = vec![[0.0f32; 3]; w * h];
    let mut instance = vec![ID_NONE; w * h];
    let world_to_camera: Matrix4<f64> = crate::core::geometry::pose::rigid_inverse(camera_to_world);
    let mut target = Target {
        width: w,
        height: h,
        fx: intrinsics.fx as f32,
        fy: intrinsics.fy as f32,
        cx: intrinsics.cx as f32,
        cy: intrinsics.cy as f32,
        depth: &mut depth,
        rgb: &mut rgb,
        instance: &mut instance,
    };
    let mut camera_vertices: Vec<[f32; 3]> = Vec::new();
    for inst in &world.instances {
        if !box_visible(&world_to_camera, inst, &target) {
            continue;
        }
        // Model → camera, composed in f64 then rounded.
        let m = &inst.world_from_model;
        let mut wm = Matrix4::<f64>::identity();
        for (row, values) in m.iter().enumerate() {
            for (col, v) in values.iter().enumerate() {
                wm[(row, col)] = *v as f64;
            }
        }
        let cm = world_to_camera * wm;
        let c: [[f32; 4]; 3] = std::array::from_fn(|r| std::array::from_fn(|k| cm[(r, k)] as f32));
        camera_vertices.clear();
        camera_vertices.extend(inst.mesh.positions.iter().map(|p| affine(&c, p)));
        let mesh = &inst.mesh;
        for (ti, tri) in mesh.triangles.iter().enumerate() {
            let v = [tri[0] as usize, tri[1] as usize, tri[2] as usize];
            let p = [
                camera_vertices[v[0]],
                camera_vertices[v[1]],
                camera_vertices[v[2]],
            ];
            let near = [-p[0][2] >= NEAR_M, -p[1][2] >= NEAR_M, -p[2][2] >= NEAR_M];
            if !near[0] && !near[1] && !near[2] {
                continue;
            }
            let material = &mesh.materials[mesh.triangle_material[ti] as usize];
            let shade = inst.triangle_shade[ti];
            let cv = |k: usize| ClipVertex {
                p: p[k],
                uv: mesh.uvs[v[k]],
            };
            if near[0] && near[1] && near[2] {
                let s = [
                    target.project(&cv(0)),
                    target.project(&cv(1)),
                    target.project(&cv(2)),
                ];
                target.triangle(s, inst.id, shade, material);
            } else {
                let mut poly = [cv(0); 4];
                let n = clip_near([cv(0), cv(1), cv(2)], &mut poly);
                for k in 1..n.saturating_sub(1) {
                    let s = [
                        target.project(&poly[0]),
                        target.project(&poly[k]),
                        target.project(&poly[k + 1]),
                    ];
                    target.triangle(s, inst.id, shade, material);
                }
            }
        }
    }
    for i in 0..w * h {
        if !depth[i].is_finite() || depth[i] > max_depth_m {
            depth[i] = 0.0;
            instance[i] = ID_NONE;
        }
    }
    RenderedFrame {
        width: w,
        height: h,
        rgb,
        depth_m: depth,
        instance,
    }
}

/// False when the instance's world box lies wholly outside one side of the view frustum.
fn box_visible(world_to_camera: &Matrix4<f64>, inst: &Instance, target: &Target) -> bool {
    let (lo, hi) = (inst.bounds_min, inst.bounds_max);
    let mut outside = [true; 5];
    let (w, h) = (target.width as f64, target.height as f64);
    let (fx, fy, cx, cy) = (
        target.fx as f64,
        target.fy as f64,
        target.cx as f64,
        target.cy as f64,
    );
    for k in 0..8 {
        let corner = Vector3::new(
            if k & 1 == 0 { lo[0] } else { hi[0] } as f64,
            if k & 2 == 0 { lo[1] } else { hi[1] } as f64,
            if k & 4 == 0 { lo[2] } else { hi[2] } as f64,
        );
        let p = world_to_camera.fixed_view::<3, 3>(0, 0) * corner
            + world_to_camera.fixed_view::<3, 1>(0, 3);
        let d = -p.z;
        outside[0] &= d < NEAR_M as f64;
        outside[1] &= fx * p.x > (w - cx + 1.0) * d;
        outside[2] &= fx * p.x < -(cx + 1.0) * d;
        outside[3] &= -fy * p.y > (h - cy + 1.0) * d;
        outside[4] &= -fy * p.y < -(cy + 1.0) * d;
    }
    !outside.iter().any(|o| *o)
}

/// Renders many views in parallel (one per pose, in order).
pub fn render_all(
    world: &World,
    poses: &[Pose],
    intrinsics: &Intrinsics,
    max_depth_m: f32,
) -> Vec<RenderedFrame> {
    poses
        .par_iter()
        .map(|p| render(world, p, intrinsics, max_depth_m))
        .collect()
}
