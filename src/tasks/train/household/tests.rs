//! Tests of the household module.

use super::*;
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};

use crate::models::household::{HouseholdImageTower, HouseholdVlConfig};

fn assert_close(a: [f32; 3], b: [f32; 3]) {
    assert!(
        a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-6),
        "{a:?} vs {b:?}"
    );
}

#[test]
fn colour_matrices_rotate_hues_about_the_grey_axis() {
    let red = [1.0, 0.0, 0.0];
    assert_close(
        apply_colour(&colour_matrix(0.0, 1.0, 1.0), [0.2, 0.5, 0.9]),
        [0.2, 0.5, 0.9],
    );
    // A third of a turn about (1, 1, 1) takes red to green and green to blue.
    let third = colour_matrix(2.0 * std::f64::consts::FRAC_PI_3, 1.0, 1.0);
    assert_close(apply_colour(&third, red), [0.0, 1.0, 0.0]);
    assert_close(apply_colour(&third, [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]);
    // No saturation: the grey of the same mean, then scaled by the brightness; greys only scale.
    let m = colour_matrix(1.0, 0.0, 0.9);
    assert_close(apply_colour(&m, red), [0.3, 0.3, 0.3]);
    assert_close(
        apply_colour(&colour_matrix(2.5, 0.7, 0.8), [0.5; 3]),
        [0.4; 3],
    );
}

#[test]
fn recolouring_changes_only_the_listed_instances() {
    let mut frame = crate::sim::raster::RenderedFrame {
        width: 3,
        height: 1,
        rgb: vec![[1.0, 0.0, 0.0]; 3],
        depth_m: vec![1.0; 3],
        instance: vec![0, 1, 2],
    };
    let third = colour_matrix(2.0 * std::f64::consts::FRAC_PI_3, 1.0, 1.0);
    recolour(&mut frame, &[None, Some(third)]);
    assert_close(frame.rgb[0], [1.0, 0.0, 0.0]);
    assert_close(frame.rgb[1], [0.0, 1.0, 0.0]);
    // Id 2 is past the table's end: unchanged.
    assert_close(frame.rgb[2], [1.0, 0.0, 0.0]);
}

#[test]
fn seeded_init_is_reproducible_and_kaiming_scaled() {
    let model = HouseholdVlConfig {
        batch_norm: true,
        ..HouseholdVlConfig::default()
    };
    let init = |seed: u64| {
        let vm = VarMap::new();
        HouseholdImageTower::new(
            VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
            &model,
        )
        .unwrap();
        seeded_init(&vm, seed).unwrap();
        variable_values(&vm).unwrap()
    };
    let (a, b, c) = (init(5), init(5), init(6));
    assert_eq!(a, b, "same seed, same weights");
    assert_ne!(a, c, "another seed, other weights");
    let get = |name: &str| &a.iter().find(|(k, _)| k == name).unwrap().1;
    // conv2: 128 × 64 × 3 × 3, fan-in 576: std √(2 / 576) ≈ 0.0589.
    let w = get("conv2.weight");
    let std = (w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32).sqrt();
    assert!((std - (2.0f32 / 576.0).sqrt()).abs() < 0.002, "std {std}");
    // Biases within ±1/√fan-in (global_proj: fan-in 192), batch norms at the identity.
    assert!(get("global_proj.bias")
        .iter()
        .all(|v| v.abs() <= 1.0 / 192f32.sqrt()));
    assert!(get("bn1.weight").iter().all(|v| *v == 1.0));
    assert!(get("bn1.running_var").iter().all(|v| *v == 1.0));
}

#[test]
fn mask_patch_labels_need_half_a_patch() {
    // 8 × 8 mask, 2 × 2 grid of 4-px patches: the top-left patch fully covered, the top-right one half
    // (8 of 16 px), the bottom-left 7 of 16 px, the bottom-right empty.
    let size = 8;
    let mut mask = vec![false; size * size];
    let mut paint = |x0: usize, x1: usize, y0: usize, y1: usize| {
        for y in y0..y1 {
            for x in x0..x1 {
                mask[y * size + x] = true;
            }
        }
    };
    paint(0, 4, 0, 4);
    paint(4, 8, 0, 2);
    paint(0, 4, 4, 5);
    paint(0, 3, 5, 6);
    assert_eq!(
        mask_patch_labels(&mask, size, 2, 7),
        vec![Some(7), Some(7), None, None]
    );
}

#[test]
fn crop_mask_follows_the_crop_window() {
    // A 32 × 32 instance image with object 5 on x 8..=15, y 10..=13 (bbox [8, 10, 15, 13]).
    let size = 32;
    let mut instance = vec![0u16; size * size];
    for y in 10..=13 {
        for x in 8..=15 {
            instance[y * size + x] = 5;
        }
    }
    let bbox = [8, 10, 15, 13];
    // Longer side 7 px: half = 7 · 0.6 + 4 = 8.2, centre (11.5, 11.5) -> window x, y 3..=18 (side 16).
    let (x0, y0, side) = crop_window(size, bbox);
    assert_eq!((x0, y0, side), (3, 3, 16));
    // At the window's own resolution the mask is the object's pixels, shifted by the window origin.
    let mask = crop_mask(&instance, size, bbox, 5, side);
    for y in 0..side {
        for x in 0..side {
            let inside = (8..=15).contains(&(x + x0)) && (10..=13).contains(&(y + y0));
            assert_eq!(mask[y * side + x], inside, "pixel ({x}, {y})");
        }
    }
    // Resized to twice the side: every mask pixel doubles; other ids are not the object.
    let big = crop_mask(&instance, size, bbox, 5, 2 * side);
    assert_eq!(big.iter().filter(|m| **m).count(), 4 * 8 * 4);
    assert!(crop_mask(&instance, size, bbox, 6, side).iter().all(|m| !m));
    // The RGB crop is cut from the same window: a pixel painted at the window's corner lands at (0, 0).
    let mut rgb = vec![0f32; 3 * size * size];
    rgb[y0 * size + x0] = 1.0;
    assert_eq!(crop_resized(&rgb, size, bbox, side)[0], 1.0);
}
