//! Pinhole intrinsics and RNR-Map's ray convention.

use serde::{Deserialize, Serialize};

use crate::core::error::{Error, Result};

/// Pinhole intrinsics in pixels.
///
/// The ray of integer pixel (u, v) (u = column, v = row) is `((u - cx)/fx, -(v - cy)/fy, -1)` in camera axes:
/// no +0.5 pixel-centre shift, as RNR-Map. With `cx = W/2, cy = H/2` this is exactly RNR-Map's convention
/// (RNR stores `fy` negated instead of negating the row term). Depth is planar, along -z.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Square image with a horizontal field of view of 90°, principal point at (W/2, H/2): Habitat's and
    /// RNR-Map's default camera (`fx = fy = res / 2`).
    pub fn square_90deg(res: u32) -> Self {
        let f = res as f64 / 2.0;
        Intrinsics {
            width: res,
            height: res,
            fx: f,
            fy: f,
            cx: res as f64 / 2.0,
            cy: res as f64 / 2.0,
        }
    }

    /// Checks sizes and focal lengths are positive and finite.
    pub(crate) fn validate(&self) -> Result<()> {
        let ok = self.width > 0
            && self.height > 0
            && crate::core::image::check_image_size(self.width as u64, self.height as u64).is_ok()
            && [self.fx, self.fy, self.cx, self.cy]
                .iter()
                .all(|v| v.is_finite())
            && self.fx > 0.0
            && self.fy > 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::Config(format!(
                "intrinsics must have a positive width and height of at most {} pixels a side ({} in all) and finite, \
                 positive fx/fy, got {self:?}",
                crate::core::image::MAX_IMAGE_SIDE_PX,
                crate::core::image::MAX_IMAGE_PIXELS
            )))
        }
    }

    /// The same camera sampled at another resolution: focal lengths and principal point scale with the image
    /// (RNR-Map's `K * ratio`).
    pub fn scaled_to(&self, width: u32, height: u32) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Intrinsics {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
        }
    }

    /// Un-normalised camera-frame ray directions of every pixel, row-major (`[v * W + u]`), z = -1, in f32
    /// with RNR-Map's arithmetic: `((u - cx)/fx, (v - cy)/(-fy), -1)`.
    pub fn camera_rays(&self) -> Vec<[f32; 3]> {
        let (fx, fy, cx, cy) = (
            self.fx as f32,
            -(self.fy as f32),
            self.cx as f32,
            self.cy as f32,
        );
        let mut rays = Vec::with_capacity((self.width * self.height) as usize);
        for v in 0..self.height {
            for u in 0..self.width {
                rays.push([(u as f32 - cx) / fx, (v as f32 - cy) / fy, -1.0]);
            }
        }
        rays
    }
}
