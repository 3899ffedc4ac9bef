//! The top-down grid of the map.
//!
//! `S × S` square cells of `cell_size_m`, centred on the map origin. Cell `(r, q)` covers
//! `x ∈ [(r - S/2)·c, (r - S/2 + 1)·c)` and `z ∈ [(q - S/2)·c, (q - S/2 + 1)·c)` in the map frame:
//! row ↔ x, column ↔ z, as RNR-Map. Height (y) is not gridded.

use serde::{Deserialize, Serialize};

use super::pose::{yaw_pose, Pose};
use crate::core::error::{Error, Result};

/// Size and resolution of the grid. Default: RNR-Map's 128 × 128 cells of 0.25 m (32 m × 32 m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridSpec {
    /// Cells per side (`S`); must be even.
    pub size_cells: usize,
    /// Side of one cell in metres (`c`).
    pub cell_size_m: f64,
}

impl Default for GridSpec {
    fn default() -> Self {
        GridSpec {
            size_cells: 128,
            cell_size_m: 0.25,
        }
    }
}

impl GridSpec {
    /// A validated grid spec.
    pub fn new(size_cells: usize, cell_size_m: f64) -> Result<Self> {
        let spec = GridSpec {
            size_cells,
            cell_size_m,
        };
        spec.validate()?;
        Ok(spec)
    }

    /// Checks the size is even and positive and the cell size positive and finite.
    pub(crate) fn validate(&self) -> Result<()> {
        if self.size_cells == 0 || !self.size_cells.is_multiple_of(2) || self.size_cells > 16384 {
            return Err(Error::Config(format!(
                "grid size must be an even number of cells in 2..=16384, got {}",
                self.size_cells
            )));
        }
        if !(self.cell_size_m.is_finite() && self.cell_size_m > 0.0) {
            return Err(Error::Config(format!(
                "cell size must be a positive number of metres, got {}",
                self.cell_size_m
            )));
        }
        Ok(())
    }

    /// Half the side of the mapped square, metres (RNR-Map's `coordinate_scale / 2`, 16 m by default).
    pub fn half_extent_m(&self) -> f64 {
        self.size_cells as f64 * self.cell_size_m / 2.0
    }

    /// Number of cells, `S²`.
    pub fn num_cells(&self) -> usize {
        self.size_cells * self.size_cells
    }

    /// The cell containing map-frame point `(x, z)`, or `None` outside the grid. Uses RNR-Map's f32
    /// arithmetic (`floor((x / half_extent) · S/2 + S/2)`) so that cell assignments match it exactly.
    ///
    /// ```
    /// let grid = lernr::GridSpec::default(); // 128 cells of 0.25 m: 32 m across, the map origin in the middle
    /// assert_eq!(grid.cell_of(0.0, 0.0), Some((64, 64)));
    /// assert_eq!(grid.cell_of(-0.1, 0.3), Some((63, 65))); // rows follow x, columns z
    /// assert_eq!(grid.cell_center_m(63, 65), (-0.125, 0.375));
    /// assert_eq!(grid.cell_of(16.0, 0.0), None); // outside the grid
    /// ```
    #[inline]
    pub fn cell_of(&self, x: f32, z: f32) -> Option<(usize, usize)> {
        let half = self.half_extent_m() as f32;
        let s2 = (self.size_cells / 2) as f32;
        let xn = x / half;
        let zn = z / half;
        if !(-1.0..1.0).contains(&xn) || !(-1.0..1.0).contains(&zn) {
            return None;
        }
        let r = (xn * s2 + s2).floor() as usize;
        let q = (zn * s2 + s2).floor() as usize;
        if r < self.size_cells && q < self.size_cells {
            Some((r, q))
        } else {
            None
        }
    }

    /// Map-frame `(x, z)` of a cell's centre, metres.
    pub fn cell_center_m(&self, row: usize, col: usize) -> (f64, f64) {
        let s2 = (self.size_cells / 2) as f64;
        (
            (row as f64 + 0.5 - s2) * self.cell_size_m,
            (col as f64 + 0.5 - s2) * self.cell_size_m,
        )
    }

    /// Map-frame `(x, z)` of a cell's lower corner, metres (Le-RNR-Map's `x = (r - S/2)·c`).
    pub fn cell_corner_m(&self, row: usize, col: usize) -> (f64, f64) {
        let s2 = (self.size_cells / 2) as f64;
        (
            (row as f64 - s2) * self.cell_size_m,
            (col as f64 - s2) * self.cell_size_m,
        )
    }

    /// The 3-D goal pose (camera_to_world) of a cell, by the Le-RNR-Map appendix:
    /// `R_t3D = R_origin⁻¹ · R_t2D`, where `R_origin⁻¹ = map_to_world` and `R_t2D` is a yaw-only pose at the
    /// cell centre on the map plane (y = 0, the first camera's height) heading `yaw_rad`.
    pub(crate) fn goal_pose(
        &self,
        row: usize,
        col: usize,
        yaw_rad: f64,
        map_to_world: &Pose,
    ) -> Pose {
        let (x, z) = self.cell_center_m(row, col);
        map_to_world * yaw_pose(x, 0.0, z, yaw_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_rnr_grid() {
        let g = GridSpec::default();
        assert_eq!(g.half_extent_m(), 16.0);
        // RNR: row = int(x/16*64 + 64)
        assert_eq!(g.cell_of(0.0, 0.0), Some((64, 64)));
        assert_eq!(g.cell_of(-0.01, 0.26), Some((63, 65)));
        assert_eq!(g.cell_of(-16.0, 15.99), Some((0, 127)));
        assert_eq!(g.cell_of(16.0, 0.0), None);
        assert_eq!(g.cell_of(0.0, -16.01), None);
        assert_eq!(g.cell_center_m(64, 63), (0.125, -0.125));
        assert_eq!(g.cell_corner_m(66, 60), (0.5, -1.0));
    }

    #[test]
    fn cells_cover_their_interval() {
        let g = GridSpec::new(40, 0.2).unwrap();
        for r in 0..40 {
            let (x, z) = g.cell_center_m(r, 39 - r);
            assert_eq!(g.cell_of(x as f32, z as f32), Some((r, 39 - r)));
        }
        assert!(GridSpec::new(3, 0.25).is_err());
        assert!(GridSpec::new(128, 0.0).is_err());
    }

    #[test]
    fn goal_pose_follows_the_appendix() {
        let g = GridSpec::default();
        let map_to_world = yaw_pose(10.0, 1.25, 5.0, std::f64::consts::FRAC_PI_2);
        let p = g.goal_pose(68, 64, 0.0, &map_to_world);
        // cell centre (1.125, 0.125) in the map; rotated by +90° about y: x' = z, z' = -x
        assert!((p[(0, 3)] - (10.0 + 0.125)).abs() < 1e-12);
        assert!((p[(1, 3)] - 1.25).abs() < 1e-12);
        assert!((p[(2, 3)] - (5.0 - 1.125)).abs() < 1e-12);
    }
}
