//! The learned localizer's inputs and features: the normalised cell features laid out as grids (with an
//! observed mask) for [`LocatorNet`]'s key and query encoders, and their outputs read back per cell.

use candle_core::{Device, Module, Tensor};

use crate::core::error::Result;
use crate::map::LatentMap;
use crate::models::locator::LocatorNet;

use super::features::{raw_cell_features, Normalizer};
use super::QueryPatch;

/// A grid of cell features: `[channels + 1, rows, cols]` (the last channel 1 on cells with features), its
/// top-left corner in the coordinates the cells are given in, and where each cell lies in it.
#[derive(Debug, Clone)]
pub(crate) struct GridInput {
    pub(crate) data: Vec<f32>,
    pub(crate) channels: usize,
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    /// `(row, col)` of the grid's first cell.
    #[cfg_attr(not(feature = "train"), allow(dead_code))]
    pub(crate) origin: (i64, i64),
    /// Per cell with features: its index `row · cols + col` in the grid.
    pub(crate) cells: Vec<usize>,
}

/// Cells of zeros around the outermost cells with features in a grid (beyond them the convolutions' zero padding
/// reads zeros too; training and inference lay grids out alike).
const GRID_MARGIN: i64 = 2;

impl GridInput {
    /// Lays out `features` `[n, dim]` of cells at `positions` (row, col).
    pub(crate) fn new(positions: &[(i64, i64)], features: &[f32], dim: usize) -> Self {
        let (mut r0, mut r1, mut c0, mut c1) = (i64::MAX, i64::MIN, i64::MAX, i64::MIN);
        for &(r, c) in positions {
            (r0, r1, c0, c1) = (r0.min(r), r1.max(r), c0.min(c), c1.max(c));
        }
        if positions.is_empty() {
            (r0, r1, c0, c1) = (0, 0, 0, 0);
        }
        let origin = (r0 - GRID_MARGIN, c0 - GRID_MARGIN);
        let rows = (r1 - r0 + 1 + 2 * GRID_MARGIN) as usize;
        let cols = (c1 - c0 + 1 + 2 * GRID_MARGIN) as usize;
        let plane = rows * cols;
        let channels = dim + 1;
        let mut data = vec![0f32; channels * plane];
        let mut cells = Vec::with_capacity(positions.len());
        for (j, &(r, c)) in positions.iter().enumerate() {
            let k = (r - origin.0) as usize * cols + (c - origin.1) as usize;
            for ch in 0..dim {
                data[ch * plane + k] = features[j * dim + ch];
            }
            data[dim * plane + k] = 1.0;
            cells.push(k);
        }
        GridInput {
            data,
            channels,
            rows,
            cols,
            origin,
            cells,
        }
    }

    /// As a `[1, channels, rows, cols]` tensor.
    pub(crate) fn tensor(&self) -> candle_core::Result<Tensor> {
        Tensor::from_slice(
            &self.data,
            (1, self.channels, self.rows, self.cols),
            &Device::Cpu,
        )
    }
}

/// A map's observed cells (ascending) as a grid of normalised features.
pub(crate) fn map_grid(map: &LatentMap, normalizer: &Normalizer) -> (Vec<usize>, GridInput) {
    let (observed, raw) = raw_cell_features(map);
    let s = map.grid.size_cells;
    let positions: Vec<(i64, i64)> = observed
        .iter()
        .map(|&c| ((c / s) as i64, (c % s) as i64))
        .collect();
    let dim = raw.len() / observed.len().max(1);
    let grid = GridInput::new(&positions, &normalizer.apply(&raw), dim);
    (observed, grid)
}

/// A query's cells (at their offsets) as a grid of features normalised by the map's statistics.
pub(crate) fn query_grid(query: &QueryPatch, normalizer: &Normalizer) -> GridInput {
    let positions: Vec<(i64, i64)> = query
        .offsets_cells
        .iter()
        .map(|o| (o[0] as i64, o[1] as i64))
        .collect();
    let raw = query.raw_features();
    GridInput::new(
        &positions,
        &normalizer.apply(&raw),
        raw.len() / query.len().max(1),
    )
}

/// The encoder's output `[1, D, rows, cols]` read back at the grid's cells: `[n, D]`.
pub(crate) fn read_cells(grid: &GridInput, out: &Tensor) -> Result<Vec<f32>> {
    let d = out.dim(1)?;
    let flat: Vec<f32> = out
        .squeeze(0)?
        .flatten_from(1)?
        .t()?
        .contiguous()?
        .flatten_all()?
        .to_vec1()?;
    let mut cells = Vec::with_capacity(grid.cells.len() * d);
    for &k in &grid.cells {
        cells.extend_from_slice(&flat[k * d..(k + 1) * d]);
    }
    Ok(cells)
}

/// The key features `[observed, D]` of a map.
pub(crate) fn key_features(net: &LocatorNet, grid: &GridInput) -> Result<Vec<f32>> {
    let out = net.key.forward(&grid.tensor()?)?;
    read_cells(grid, &out)
}

/// The query features `[n, D]` of a query.
pub(crate) fn query_features(net: &LocatorNet, grid: &GridInput) -> Result<Vec<f32>> {
    let out = net.query.forward(&grid.tensor()?)?;
    read_cells(grid, &out)
}
