//! Tests of the fusion module.

use super::*;

use crate::core::geometry::pose::Pose;
use crate::core::geometry::{GridSpec, Intrinsics};
use crate::vl::{PatchWeighting, VlIdentity};

#[test]
fn weighted_merge_is_the_weighted_mean_over_frames() {
    let identity = VlIdentity {
        backend: "test".into(),
        weights: "none".into(),
        sha256: "0".into(),
        dim: 2,
        config_sha256: None,
        bridge: None,
    };
    let mut vl = VlChannels {
        weight_sum: vec![0.0; 3],
        mode: VlMode::Dense,
        weighting: PatchWeighting::Confidence,
        identity,
        data: vec![0.0; 2 * 3],
        count: vec![0; 3],
    };
    // Frame 1: pixels 0 and 1 land in cell 1 (weights 0.25 and 0.75), pixel 2 in cell 2 (weight 0.5).
    let values = [[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]];
    let hits = [(1, 0), (1, 1), (2, 2)];
    merge_frame_weighted(&hits, 2, |p| &values[p][..], &[0.25, 0.75, 0.5], &mut vl);
    // Cell-major [D, S]: channel 0 of cells 0..3, then channel 1.
    assert_eq!(vl.data, vec![0.0, 0.25, 0.6, 0.0, 0.75, 0.8]);
    assert_eq!(
        (vl.count.clone(), vl.weight_sum.clone()),
        (vec![0, 2, 1], vec![0.0, 1.0, 0.5])
    );
    // Frame 2: one pixel of weight 1 in cell 1 holding (1, 0): (1 · (0.25, 0.75) + 1 · (1, 0)) / 2.
    merge_frame_weighted(&[(1, 0)], 2, |_| &[1.0, 0.0][..], &[1.0], &mut vl);
    assert_eq!((vl.data[1], vl.data[4]), (0.625, 0.375));
    assert_eq!((vl.count[1], vl.weight_sum[1]), (3, 2.0));
}

/// An empty 8 × 8 map of 0.25 m cells with `latent_dim` codes, and a one-pixel camera looking along −z (its point
/// 1 m ahead falls into cell (4, 0) from the map origin).
fn one_pixel_camera_over_8_cells(latent_dim: usize) -> (LatentMap, Intrinsics) {
    let map = LatentMap::new(
        GridSpec::new(8, 0.25).unwrap(),
        latent_dim,
        Pose::identity(),
        HeightConfig::default(),
    )
    .unwrap();
    let intrinsics = Intrinsics {
        width: 1,
        height: 1,
        fx: 1.0,
        fy: 1.0,
        cx: 0.0,
        cy: 0.0,
    };
    (map, intrinsics)
}

#[test]
fn nav_stats_keep_the_lowest_and_highest_obstacle_points_of_a_cell() {
    // One pixel looking along −z: a point 1 m ahead at the camera's height, cell (4, 0).
    let (mut map, intrinsics) = one_pixel_camera_over_8_cells(32);
    let mut camera_to_map = Pose::identity();
    map.accumulate_points(&[1.0], None, &intrinsics, &camera_to_map);
    // The same cell seen from 0.5 m lower (0.75 m above the floor), and its floor from 1.2 m lower.
    camera_to_map[(1, 3)] = -0.5;
    map.accumulate_points(&[1.0], None, &intrinsics, &camera_to_map);
    camera_to_map[(1, 3)] = -1.2;
    map.accumulate_points(&[1.0], None, &intrinsics, &camera_to_map);
    let cell = 4 * 8;
    assert_eq!(map.heights.point_count[cell], 3);
    assert_eq!(map.heights.floor_count[cell], 1);
    assert_eq!(map.heights.obstacle_count[cell], 2);
    assert_eq!(map.heights.obstacle_top_m[cell], 0.0);
    assert_eq!(map.heights.obstacle_bottom_m[cell], -0.5);
    // Cells without obstacle points: no top, no bottom.
    assert_eq!(map.heights.obstacle_top_m[cell + 1], f32::NEG_INFINITY);
    assert_eq!(map.heights.obstacle_bottom_m[cell + 1], f32::INFINITY);
}

#[test]
fn cell_colours_are_the_mean_of_the_points_below_robot_height_and_survive_the_file() {
    let (mut map, intrinsics) = one_pixel_camera_over_8_cells(4);
    // A point 1 m ahead at camera height (0.25 m below robot height: counted), twice in two colours…
    let mut camera_to_map = Pose::identity();
    map.accumulate_points(&[1.0], Some(&[1.0, 0.0, 0.2]), &intrinsics, &camera_to_map);
    map.accumulate_points(&[1.0], Some(&[0.0, 1.0, 0.4]), &intrinsics, &camera_to_map);
    // …and one from a camera 0.5 m higher (1.75 m above the floor: the wall above the robot, not counted).
    camera_to_map[(1, 3)] = 0.5;
    map.accumulate_points(&[1.0], Some(&[0.0, 0.0, 1.0]), &intrinsics, &camera_to_map);
    // Without colours (a caller that has none): heights only.
    camera_to_map[(1, 3)] = 0.0;
    map.accumulate_points(&[1.0], None, &intrinsics, &camera_to_map);
    let cell = 4 * 8;
    let colours = map.colours.as_ref().unwrap();
    assert_eq!(colours.count[cell], 2);
    assert_eq!(map.heights.point_count[cell], 4);
    let mean: Vec<f32> = (0..3).map(|ch| colours.mean_rgb[ch * 64 + cell]).collect();
    assert!(
        (mean[0] - 0.5).abs() < 1e-6
            && (mean[1] - 0.5).abs() < 1e-6
            && (mean[2] - 0.3).abs() < 1e-6,
        "{mean:?}"
    );
    assert_eq!(colours.rgb8(cell), Some([128, 128, 77]));
    assert_eq!(colours.rgb8(cell + 1), None);

    // The file keeps them; a map written before colours (no colour tensors) loads without them.
    let path = std::path::Path::new("colours.safetensors");
    let bytes = crate::map::file::map_to_bytes(&map, path).unwrap();
    let back = crate::map::file::read_map_bytes(path, &bytes).unwrap();
    assert_eq!(back, map);
    let mut old = map.clone();
    old.colours = None;
    let old_bytes = crate::map::file::map_to_bytes(&old, path).unwrap();
    assert!(old_bytes.len() < bytes.len());
    assert_eq!(
        crate::map::file::read_map_bytes(path, &old_bytes)
            .unwrap()
            .colours,
        None
    );
}

#[test]
fn pixel_major_upsampling_gives_the_planar_numbers() {
    for (g, out, d) in [(8, 64, 5), (7, 32, 3), (4, 4, 2)] {
        let dense = crate::vl::DenseFeatures {
            grid_h: g,
            grid_w: g,
            dim: d,
            data: (0..g * g * d)
                .map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0)
                .collect(),
        };
        let planar = upsample_dense(&dense, out, out);
        let pixel_major = upsample_dense_pixel_major(&dense, out, out);
        let n = out * out;
        for p in 0..n {
            for ch in 0..d {
                assert_eq!(
                    planar[ch * n + p],
                    pixel_major[p * d + ch],
                    "pixel {p} channel {ch}"
                );
            }
        }
    }
}
