//! Tests of the decoder module.

use super::*;

#[test]
fn sgemm_matches_naive() {
    let (m, n, k) = (5, 7, 3);
    let a: Vec<f32> = (0..m * k).map(|v| v as f32 * 0.5 - 3.0).collect();
    let w: Vec<f32> = (0..n * k).map(|v| (v as f32).sin()).collect(); // [n, k]
    let mut c = vec![1f32; m * n];
    crate::kernels::sgemm_rows(m, n, k, &a, &w, 1, k, &mut c, true, 1);
    for i in 0..m {
        for j in 0..n {
            let want: f32 = 1.0 + (0..k).map(|q| a[i * k + q] * w[j * k + q]).sum::<f32>();
            assert!((c[i * n + j] - want).abs() < 1e-5);
        }
    }
}

#[test]
fn local_coordinates_and_lookup_follow_gsn() {
    // cell 64 of 128 starts at normalised 0: its centre is local 0, its edges ±1.
    assert!((local_coordinate(0.5 / 64.0, 128.0)).abs() < 1e-6);
    assert!((local_coordinate(0.25 / 64.0, 128.0) + 0.5).abs() < 1e-6);
    let data: Vec<f32> = (0..4 * 4).map(|v| v as f32).collect();
    let grid = CellLatents {
        size_cells: 4,
        channels: 1,
        data: &data,
        half_extent_m: 1.0,
    };
    let mut out = [0f32];
    // centre of cell (row 1, col 2): normalised row = (1.5/4)*2-1, col = (2.5/4)*2-1
    sample_latent(&grid, -0.25, 0.25, &mut out);
    assert!((out[0] - 6.0).abs() < 1e-6);
    // half-way between columns 2 and 3 of row 0
    sample_latent(&grid, -0.75, 0.5, &mut out);
    assert!((out[0] - 2.5).abs() < 1e-6);
    // beyond the last column: zero padding halves the value
    sample_latent(&grid, -0.75, 1.0, &mut out);
    assert!((out[0] - 1.5).abs() < 1e-6);
}

#[test]
fn row_positional_encoding_matches_the_per_point_one() {
    let freqs: Vec<f32> = (0..10).map(|k| (1u32 << k) as f32).collect();
    let xs: Vec<[f32; 3]> = (0..37)
        .map(|i| {
            let t = i as f32;
            [
                (t * 0.37).sin() * 3.0,
                t * 0.05 - 1.0,
                (t * 0.11).cos() * 2.5,
            ]
        })
        .collect();
    let width = 3 + 6 * freqs.len();
    let mut rows = vec![0f32; xs.len() * width];
    let (mut a, mut s, mut c) = (Vec::new(), Vec::new(), Vec::new());
    super::nerf::positional_encoding_rows(&xs, &freqs, &mut rows, &mut a, &mut s, &mut c);
    let mut one = vec![0f32; width];
    for (i, x) in xs.iter().enumerate() {
        super::nerf::positional_encoding(x, &freqs, &mut one);
        for (j, (got, want)) in rows[i * width..(i + 1) * width]
            .iter()
            .zip(&one)
            .enumerate()
        {
            assert!(
                (got - want).abs() <= 1e-6,
                "point {i}, entry {j}: {got} vs {want}"
            );
        }
    }
}

#[test]
fn rays_are_batched_by_bearing_with_columns_kept_in_order() {
    // a level camera's 3 × 4 image, rays row by row: each column shares a bearing
    let rays: Vec<Ray> = (0..3)
        .flat_map(|row| {
            (0..4).map(move |col| Ray {
                origin: [0.0, 1.0, 0.0],
                direction: [col as f32 * 0.5 - 0.75, 0.5 - row as f32 * 0.5, -1.0],
            })
        })
        .collect();
    // bearings atan2(x, −1): −2.90 (column 1), −2.50 (0), 2.50 (3), 2.90 (2) — wrapping at ±π straight
    // ahead — and each column whole, top to bottom
    assert_eq!(
        super::march::bearing_order(&rays),
        vec![1, 5, 9, 0, 4, 8, 3, 7, 11, 2, 6, 10]
    );
}

#[test]
fn a_surface_hint_opens_the_window_one_coarse_step_before_it_on_a_coarse_sample() {
    // samples every 0.5 m from 0 along +z; a wall cell over z in [2.5, 3.0)
    let t_vals: Vec<f32> = (0..16).map(|i| i as f32 * 0.5).collect();
    let ray = Ray {
        origin: [0.0, 1.0, 0.0],
        direction: [0.0, 0.0, 1.0],
    };
    let wall = |p: &[f32; 3]| (2.5..3.0).contains(&p[2]);
    // first flagged sample: 5 (2.5 m); one stride-4 step before it is sample 1, aligned down to coarse sample 0
    assert_eq!(hinted_window_start(&t_vals, &ray, 4, &wall), Some(0));
    let far_wall = |p: &[f32; 3]| p[2] >= 5.4;
    // first flagged: 11 (5.5 m) → 7 → coarse sample 4
    assert_eq!(hinted_window_start(&t_vals, &ray, 4, &far_wall), Some(4));
    // stride 2: 11 → 9 → coarse sample 8; stride 1: the sample before it
    assert_eq!(hinted_window_start(&t_vals, &ray, 2, &far_wall), Some(8));
    assert_eq!(hinted_window_start(&t_vals, &ray, 1, &far_wall), Some(10));
    // a hint at the first sample, and none at all
    assert_eq!(
        hinted_window_start(&t_vals, &ray, 4, &|_: &[f32; 3]| true),
        Some(0)
    );
    assert_eq!(
        hinted_window_start(&t_vals, &ray, 4, &|_: &[f32; 3]| false),
        None
    );
    // positions follow origin + t · direction (a ray along −x from x = 3)
    let back = Ray {
        origin: [3.0, 0.0, 0.0],
        direction: [-1.0, 0.0, 0.0],
    };
    let near_origin = |p: &[f32; 3]| p[0] < 0.25;
    // x = 3 − t < 0.25 first at t = 3.0 (sample 6); one stride-2 step before it: sample 4
    assert_eq!(
        hinted_window_start(&t_vals, &back, 2, &near_origin),
        Some(4)
    );
}
