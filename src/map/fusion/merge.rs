//! Merging one frame into the cells: back-projection, per-pixel weights, dense features upsampled.

#[allow(unused_imports)]
use super::*;
use crate::core::error::{Error, Result};
use crate::core::geometry::pose::Pose;
use crate::core::geometry::Intrinsics;
use crate::core::image::{resize_bilinear, resize_depth};
use crate::core::trajectory::RgbdFrame;
use crate::vl::{DenseFeatures, VisionLanguage};

/// Merges one frame into `[C, cells]` codes with their counts: per hit cell the frame mean of `value(pixel,
/// channel)` over its pixels, then the count-weighted running mean `w ← (w_frame·n + w·N)/(N + n)`.
pub(super) fn merge_frame(
    hits: &[(usize, usize)],
    channels: usize,
    value: impl Fn(usize, usize) -> f32,
    codes: &mut [f32],
    counts: &mut [u32],
) {
    let cells = counts.len();
    let mut sum = vec![0f32; channels];
    let mut start = 0;
    while start < hits.len() {
        let cell = hits[start].0;
        let mut end = start;
        sum.iter_mut().for_each(|v| *v = 0.0);
        while end < hits.len() && hits[end].0 == cell {
            let p = hits[end].1;
            for (ch, m) in sum.iter_mut().enumerate() {
                *m += value(p, ch);
            }
            end += 1;
        }
        let nf = (end - start) as f32;
        let old = counts[cell];
        let (of, tf) = (old as f32, old as f32 + nf);
        for (ch, m) in sum.iter().enumerate() {
            let frame_mean = m / nf;
            let w = &mut codes[ch * cells + cell];
            *w = (frame_mean * nf + *w * of) / tf;
        }
        counts[cell] = old + (end - start) as u32;
        start = end;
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
/// `weight_sums[cell]`) and the frame's samples `value(p, ch)` landing in it (pixel `p` weighing
/// `weights[p]`); `counts` still count samples.
pub(super) fn merge_frame_weighted(
    hits: &[(usize, usize)],
    channels: usize,
    value: impl Fn(usize, usize) -> f32,
    weights: &[f32],
    vl: &mut VlChannels,
) {
    let cells = vl.count.len();
    for group in hits.chunk_by(|a, b| a.0 == b.0) {
        let cell = group[0].0;
        let old = vl.weight_sum[cell];
        let added: f32 = group.iter().map(|&(_, p)| weights[p]).sum();
        let total = old + added;
        vl.count[cell] += group.len() as u32;
        if total <= 0.0 {
            continue;
        }
        for ch in 0..channels {
            let code = &mut vl.data[ch * cells + cell];
            let sum: f32 = group.iter().map(|&(_, p)| weights[p] * value(p, ch)).sum();
            *code = (*code * old + sum) / total;
        }
        vl.weight_sum[cell] = total;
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
/// re-normalised per pixel.
pub(crate) fn upsample_dense(dense: &DenseFeatures, out_h: usize, out_w: usize) -> Vec<f32> {
    let (gh, gw, d) = (dense.grid_h, dense.grid_w, dense.dim);
    let mut planar = vec![0f32; d * gh * gw];
    for p in 0..gh * gw {
        for ch in 0..d {
            planar[ch * gh * gw + p] = dense.data[p * d + ch];
        }
    }
    let mut up = resize_bilinear(&planar, d, gh, gw, out_h, out_w);
    crate::kernels::normalize_pixels(&mut up, out_h * out_w);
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
