//! Merging one frame into the cells: back-projection, per-pixel weights, dense features upsampled.

#[allow(unused_imports)]
use super::*;
use crate::core::error::{Error, Result};
use crate::core::geometry::pose::Pose;
use crate::core::geometry::Intrinsics;
use crate::core::image::{resize_bilinear, resize_depth};
use crate::core::trajectory::RgbdFrame;
use crate::vl::{DenseFeatures, VisionLanguage};
use rayon::prelude::*;

/// Channels per parallel block of [`merge_frame`] and [`merge_frame_weighted`]: the channels split evenly over
/// the pool's threads, but no block thinner than this (the RNR latents' 32 channels stay one block).
const MERGE_MIN_BLOCK_CHANNELS: usize = 64;

/// The channel blocks of a merge: `channels` cut into one block per thread, each at least
/// [`MERGE_MIN_BLOCK_CHANNELS`] wide.
fn channel_block(channels: usize) -> usize {
    channels
        .div_ceil(rayon::current_num_threads().max(1))
        .max(MERGE_MIN_BLOCK_CHANNELS)
        .min(channels.max(1))
}

/// Runs `f(c0, bc, planes)` on the channel blocks of planar `[channels, cells]` codes in parallel: `planes` holds
/// channels `c0 .. c0 + bc`.
fn par_channel_blocks(
    codes: &mut [f32],
    channels: usize,
    cells: usize,
    f: impl Fn(usize, usize, &mut [f32]) + Sync,
) {
    let block = channel_block(channels);
    codes[..channels * cells]
        .par_chunks_mut((block * cells).max(1))
        .enumerate()
        .for_each(|(bi, planes)| f(bi * block, planes.len() / cells.max(1), planes));
}

/// Merges one frame into `[C, cells]` codes with their counts: per hit cell the frame mean of the pixels'
/// codes (`add_pixel(p, c0, sum)` adds channels `c0 .. c0 + sum.len()` of pixel `p`'s code to `sum`), then
/// the count-weighted running mean `w ← (w_frame·n + w·N)/(N + n)`. Blocks of channels run in parallel; each
/// channel's arithmetic is the same whatever the blocks.
pub(super) fn merge_frame(
    hits: &[(usize, usize)],
    channels: usize,
    add_pixel: impl Fn(usize, usize, &mut [f32]) + Sync,
    codes: &mut [f32],
    counts: &mut [u32],
) {
    let cells = counts.len();
    // Each hit cell's frame sum, cell-major; then the planar codes updated plane by plane (cells in order
    // within a plane), not cell by cell across all planes (a page apart each: a TLB miss per channel).
    let groups: Vec<&[(usize, usize)]> = hits.chunk_by(|a, b| a.0 == b.0).collect();
    let counts_now: &[u32] = counts;
    par_channel_blocks(codes, channels, cells, |c0, bc, planes| {
        let mut sums = vec![0f32; groups.len() * bc];
        for (group, sum) in groups.iter().zip(sums.chunks_exact_mut(bc)) {
            for &(_, p) in group.iter() {
                add_pixel(p, c0, sum);
            }
        }
        for (j, plane) in planes.chunks_exact_mut(cells).enumerate() {
            for (g, group) in groups.iter().enumerate() {
                let cell = group[0].0;
                let nf = group.len() as f32;
                let old = counts_now[cell];
                let (of, tf) = (old as f32, old as f32 + nf);
                let frame_mean = sums[g * bc + j] / nf;
                let w = &mut plane[cell];
                *w = (frame_mean * nf + *w * of) / tf;
            }
        }
    });
    for group in &groups {
        counts[group[0].0] += group.len() as u32;
    }
}

/// The weight of each of the `lr × lr` latent pixels of a frame: [`VisionLanguage::patch_confidences`] of
/// the patch it lies in.
pub(super) fn pixel_weights(
    vl: &dyn VisionLanguage,
    dense: &DenseFeatures,
    lr: usize,
) -> Result<Vec<f32>> {
    let confidence = vl.patch_confidences(dense)?;
    let (gh, gw) = (dense.grid_h, dense.grid_w);
    if confidence.len() != gh * gw {
        return Err(Error::Input(format!(
            "{}: {} patch weights for a {gh} × {gw} patch grid",
            vl.identity().backend,
            confidence.len()
        )));
    }
    Ok((0..lr * lr)
        .map(|p| confidence[(p / lr) * gh / lr * gw + (p % lr) * gw / lr])
        .collect())
}

/// [`merge_frame`] for weighted samples: each cell becomes the weighted mean of what it held (weighing
/// `weight_sums[cell]`) and the codes `pixel_code(p)` (all channels) of the frame's pixels landing in it
/// (pixel `p` weighing `weights[p]`); `counts` still count samples. Blocks of channels run in parallel.
pub(super) fn merge_frame_weighted<'a>(
    hits: &[(usize, usize)],
    channels: usize,
    pixel_code: impl Fn(usize) -> &'a [f32] + Sync,
    weights: &[f32],
    vl: &mut VlChannels,
) {
    let cells = vl.count.len();
    // As `merge_frame`: the weighted sums first, then the planes one after another.
    let groups: Vec<&[(usize, usize)]> = hits.chunk_by(|a, b| a.0 == b.0).collect();
    let totals: Vec<(f32, f32)> = groups
        .iter()
        .map(|group| {
            let old = vl.weight_sum[group[0].0];
            let added: f32 = group.iter().map(|&(_, p)| weights[p]).sum();
            (old, old + added)
        })
        .collect();
    par_channel_blocks(&mut vl.data, channels, cells, |c0, bc, planes| {
        let mut sums = vec![0f32; groups.len() * bc];
        for (group, sum) in groups.iter().zip(sums.chunks_exact_mut(bc)) {
            // Pixel by pixel (each pixel's code is contiguous); per channel the same sum in the same order.
            for &(_, p) in group.iter() {
                let wp = weights[p];
                for (m, v) in sum.iter_mut().zip(&pixel_code(p)[c0..c0 + bc]) {
                    *m += wp * v;
                }
            }
        }
        for (j, plane) in planes.chunks_exact_mut(cells).enumerate() {
            for (g, group) in groups.iter().enumerate() {
                let (old, total) = totals[g];
                if total <= 0.0 {
                    continue;
                }
                let code = &mut plane[group[0].0];
                *code = (*code * old + sums[g * bc + j]) / total;
            }
        }
    });
    for (g, group) in groups.iter().enumerate() {
        let cell = group[0].0;
        vl.count[cell] += group.len() as u32;
        if totals[g].1 > 0.0 {
            vl.weight_sum[cell] = totals[g].1;
        }
    }
}

/// Map-frame points of every pixel with a depth reading (RNR-Map's `o + d·depth` in f32, `d = R·d_cam`
/// summed in order), `None` where depth is 0.
pub(super) fn back_project(
    intrinsics: &Intrinsics,
    camera_to_map: &Pose,
    depth_m: &[f32],
) -> Vec<Option<[f32; 3]>> {
    let r: [[f32; 3]; 3] =
        std::array::from_fn(|i| std::array::from_fn(|j| camera_to_map[(i, j)] as f32));
    let o: [f32; 3] = std::array::from_fn(|i| camera_to_map[(i, 3)] as f32);
    intrinsics
        .camera_rays()
        .iter()
        .zip(depth_m)
        .map(|(d, &depth)| {
            if depth <= 0.0 || !depth.is_finite() {
                return None;
            }
            let dw: [f32; 3] =
                std::array::from_fn(|i| d[0] * r[i][0] + d[1] * r[i][1] + d[2] * r[i][2]);
            Some(std::array::from_fn(|i| o[i] + dw[i] * depth))
        })
        .collect()
}

/// Dense features `[gh, gw, D]` bilinearly upsampled (`align_corners = False`) to `[D, out_h·out_w]` and
/// re-normalised per pixel: the planar reference of [`upsample_dense_pixel_major`].
#[cfg(test)]
pub(crate) fn upsample_dense(dense: &DenseFeatures, out_h: usize, out_w: usize) -> Vec<f32> {
    let (gh, gw, d) = (dense.grid_h, dense.grid_w, dense.dim);
    let mut planar = vec![0f32; d * gh * gw];
    for p in 0..gh * gw {
        for ch in 0..d {
            planar[ch * gh * gw + p] = dense.data[p * d + ch];
        }
    }
    let mut up = resize_bilinear(&planar, d, gh, gw, out_h, out_w);
    // Each pixel's norm as the pixel-major version sums it (its code gathered, then `sum_squares`).
    let n = out_h * out_w;
    let mut code = vec![0f32; d];
    for p in 0..n {
        for (ch, v) in code.iter_mut().enumerate() {
            *v = up[ch * n + p];
        }
        let inv = 1.0 / crate::kernels::sum_squares(&code).sqrt().max(1e-12);
        for ch in 0..d {
            up[ch * n + p] *= inv;
        }
    }
    up
}

/// [`upsample_dense`] laid out pixel-major, `[out_h·out_w, D]` (each pixel's code contiguous), with the same
/// arithmetic (the same sums in the same order, so the same numbers): what fusion reads, pixel by pixel.
pub(crate) fn upsample_dense_pixel_major(
    dense: &DenseFeatures,
    out_h: usize,
    out_w: usize,
) -> Vec<f32> {
    let (gh, gw, d) = (dense.grid_h, dense.grid_w, dense.dim);
    let ty = crate::core::image::bilinear_taps(gh, out_h);
    let tx = crate::core::image::bilinear_taps(gw, out_w);
    // Every element is written below.
    let mut up = crate::kernels::buffers::take(out_h * out_w * d);
    let patch = |y: usize, x: usize| &dense.data[(y * gw + x) * d..(y * gw + x + 1) * d];
    for (oy, &(y0, y1, h0, h1)) in ty.iter().enumerate() {
        for (ox, &(x0, x1, w0, w1)) in tx.iter().enumerate() {
            let out = &mut up[(oy * out_w + ox) * d..(oy * out_w + ox + 1) * d];
            let (a, b, c, e) = (patch(y0, x0), patch(y0, x1), patch(y1, x0), patch(y1, x1));
            for ch in 0..d {
                out[ch] = h0 * (w0 * a[ch] + w1 * b[ch]) + h1 * (w0 * c[ch] + w1 * e[ch]);
            }
            let inv = 1.0 / crate::kernels::sum_squares(out).sqrt().max(1e-12);
            out.iter_mut().for_each(|v| *v *= inv);
        }
    }
    up
}

/// Input of the encoder for one frame: `[4, R, R]` = RGB in [0, 1] and depth / `depth_max_m` clamped to
/// [0, 1] (Habitat's normalised depth), resized bilinearly (PyTorch arithmetic) to the encoder resolution.
pub fn encoder_input(frame: &RgbdFrame, img_res: usize, depth_max_m: f64) -> Vec<f32> {
    let (h, w) = (frame.height, frame.width);
    let mut out = resize_bilinear(&frame.rgb, 3, h, w, img_res, img_res);
    let depth = if (h, w) == (img_res, img_res) {
        frame.depth_m.clone()
    } else {
        resize_depth(&frame.depth_m, h, w, img_res, img_res)
    };
    let dmax = depth_max_m as f32;
    out.extend(depth.iter().map(|d| (d / dmax).clamp(0.0, 1.0)));
    out
}
