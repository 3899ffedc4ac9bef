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
    merge_frame_weighted(&hits, 2, |p, ch| values[p][ch], &[0.25, 0.75, 0.5], &mut vl);
    // Cell-major [D, S]: channel 0 of cells 0..3, then channel 1.
    assert_eq!(vl.data, vec![0.0, 0.25, 0.6, 0.0, 0.75, 0.8]);
    assert_eq!(
        (vl.count.clone(), vl.weight_sum.clone()),
        (vec![0, 2, 1], vec![0.0, 1.0, 0.5])
    );
    // Frame 2: one pixel of weight 1 in cell 1 holding (1, 0): (1 · (0.25, 0.75) + 1 · (1, 0)) / 2.
    merge_frame_weighted(&[(1, 0)], 2, |_, ch| [1.0, 0.0][ch], &[1.0], &mut vl);
    assert_eq!((vl.data[1], vl.data[4]), (0.625, 0.375));
    assert_eq!((vl.count[1], vl.weight_sum[1]), (3, 2.0));
}

#[test]
fn nav_stats_keep_the_lowest_and_highest_obstacle_points_of_a_cell() {
    let mut map = LatentMap::new(
        GridSpec::new(8, 0.25).unwrap(),
        32,
        Pose::identity(),
        HeightConfig::default(),
    )
    .unwrap();
    // One pixel looking along −z: a point 1 m ahead at the camera's height, cell (4, 0).
    let intrinsics = Intrinsics {
        width: 1,
        height: 1,
        fx: 1.0,
        fy: 1.0,
        cx: 0.0,
        cy: 0.0,
    };
    let mut camera_to_map = Pose::identity();
    map.accumulate_heights(&[1.0], &intrinsics, &camera_to_map);
    // The same cell seen from 0.5 m lower (0.75 m above the floor), and its floor from 1.2 m lower.
    camera_to_map[(1, 3)] = -0.5;
    map.accumulate_heights(&[1.0], &intrinsics, &camera_to_map);
    camera_to_map[(1, 3)] = -1.2;
    map.accumulate_heights(&[1.0], &intrinsics, &camera_to_map);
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
