//! Tests of the go module.

use super::*;

use crate::vl::DenseFeatures;

#[test]
fn coarse_to_fine_finds_a_smooth_peak() {
    let target = 1.234f64;
    let score = |yaw: f64| Ok((yaw - target).cos() as f32);
    let s = coarse_to_fine(score, 12, 5).unwrap();
    assert_eq!(s.tried.len(), 12 + 10);
    assert!((s.yaw_rad - target).abs() < 0.02, "{}", s.yaw_rad);
    let full = full_sweep(score, 360).unwrap();
    assert!((full.yaw_rad - s.yaw_rad).abs() < 0.02);
}

#[test]
fn windowed_search_stays_in_its_window() {
    // Two peaks: the global one at 2.5 rad, a local one at 0.3 rad; the window ±60° around 0 finds the
    // local one, with 4 coarse headings (at ±15°, ±45°) and 4 refinements.
    let score = |yaw: f64| {
        Ok((2.0 * (-(wrap(yaw - 2.5)).powi(2) * 8.0).exp()
            + (-(wrap(yaw - 0.3)).powi(2) * 8.0).exp()) as f32)
    };
    let s = coarse_to_fine_within(score, 0.0, 120f64.to_radians(), 4, 4).unwrap();
    assert_eq!(s.tried.len(), 4 + 8);
    assert!((s.tried[0].0 + 45f64.to_radians()).abs() < 1e-9);
    assert!((s.yaw_rad - 0.3).abs() < 0.04, "{}", s.yaw_rad);
    let full = coarse_to_fine_within(score, 0.0, std::f64::consts::TAU, 12, 5).unwrap();
    assert!((full.yaw_rad - 2.5).abs() < 0.04, "{}", full.yaw_rad);
    assert!(coarse_to_fine_within(score, 0.0, 0.0, 4, 1).is_err());
}

#[test]
fn look_pose_pitches_the_viewing_direction() {
    // Yaw 0 looks along -z; 30° down tilts the -z axis towards -y.
    let p = look_pose(1.0, 2.0, 3.0, 0.0, -30f64.to_radians());
    let forward = -p.fixed_view::<3, 1>(0, 2).into_owned();
    assert!((forward.y + 0.5).abs() < 1e-9 && (forward.z + 0.75f64.sqrt()).abs() < 1e-9);
    assert_eq!(p[(0, 3)], 1.0);
    assert!((crate::core::geometry::pose::yaw_of(&p)).abs() < 1e-9);
}

#[test]
fn upsampling_keeps_constant_grids_and_corners() {
    let up = upsample_grid(&[1.0, 1.0, 1.0, 1.0], 2, 2, 8, 8);
    assert!(up.iter().all(|v| (v - 1.0).abs() < 1e-6));
    let up = upsample_grid(&[0.0, 1.0, 0.0, 1.0], 2, 2, 4, 4);
    assert_eq!(up[0], 0.0);
    assert_eq!(up[3], 1.0);
}

#[test]
fn centre_saliency_reads_the_middle_patches() {
    // 8 × 8 grid, 2-d features: the central 2 × 2 patches (3..5) along +x, the others along +y.
    let mut data = Vec::new();
    for r in 0..8 {
        for c in 0..8 {
            let centre = (3..5).contains(&r) && (3..5).contains(&c);
            data.extend_from_slice(if centre { &[1.0, 0.0] } else { &[0.0, 1.0] });
        }
    }
    let dense = DenseFeatures {
        grid_h: 8,
        grid_w: 8,
        dim: 2,
        data,
    };
    // softmax(20 · [1, 0])₀ = 1 / (1 + e^-20) in the centre, whatever the rest shows.
    let want = 1.0 / (1.0 + (-20.0f32).exp());
    let x = centre_saliency(&dense, &[1.0, 0.0], &[vec![0.0, 1.0]], 20.0);
    assert!((x - want).abs() < 1e-6, "{x}");
    let y = centre_saliency(&dense, &[0.0, 1.0], &[vec![1.0, 0.0]], 20.0);
    assert!(y < 1e-6, "{y}");
}
