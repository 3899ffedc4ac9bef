//! Tests of the planning module.

use super::*;
use crate::core::geometry::pose::Pose;
use crate::map::LatentMap;

fn grid(rows: &[&str]) -> Occupancy {
    let s = rows.len();
    let state: Vec<CellState> = rows
        .iter()
        .flat_map(|r| {
            r.chars().map(|c| match c {
                '#' => CellState::Obstacle,
                '?' => CellState::Unknown,
                _ => CellState::Free,
            })
        })
        .collect();
    Occupancy {
        size_cells: s,
        cell_size_m: 0.25,
        traversable: state.iter().map(|c| *c == CellState::Free).collect(),
        near_obstacle: vec![false; s * s],
        state,
        config: OccupancyConfig::default(),
    }
}

#[test]
fn astar_goes_around_a_wall_without_cutting_corners() {
    let occ = grid(&[".....", ".###.", ".#...", ".#.#.", "....."]);
    let s = 5;
    let path = occ.shortest_path(2 * s + 2, 0).unwrap();
    assert_eq!(path.first(), Some(&(2 * s + 2)));
    assert_eq!(path.last(), Some(&0));
    assert!(path.iter().all(|&c| occ.traversable[c]));
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (dr, dq) = (
            (a / s) as i64 - (b / s) as i64,
            (a % s) as i64 - (b % s) as i64,
        );
        assert!(dr.abs() <= 1 && dq.abs() <= 1);
        if dr != 0 && dq != 0 {
            assert!(occ.state[(a / s) * s + b % s] != CellState::Obstacle);
            assert!(occ.state[(b / s) * s + a % s] != CellState::Obstacle);
        }
    }
    // (2,2) → (2,3)/(2,4) → up the right side → along the top: 2 + 3 + 4 moves (some diagonal).
    assert!(path.len() <= 10, "{path:?}");
}

/// A square map of 0.25 m cells laid out by `rows` (`#` obstacle), whose obstacle tops are `tops` (height
/// above the floor, metres), with its occupancy.
fn map_with_tops(rows: &[&str], tops: &[((usize, usize), f64)]) -> (LatentMap, Occupancy) {
    let mut map = LatentMap::new(
        crate::core::geometry::GridSpec::new(rows.len(), 0.25).unwrap(),
        32,
        Pose::identity(),
        crate::map::HeightConfig::default(),
    )
    .unwrap();
    let floor = -map.height_config.camera_height_m;
    for &((r, q), top) in tops {
        map.heights.obstacle_top_m[r * rows.len() + q] = (floor + top) as f32;
    }
    (map, grid(rows))
}

#[test]
fn object_estimate_finds_the_object_by_the_goal_and_skips_walls() {
    let rows = [
        "############",
        "............",
        "............",
        "............",
        "....##......",
        "....##......",
        "............",
        "............",
        ".........#..",
        "............",
        "............",
        "............",
    ];
    let mut tops: Vec<((usize, usize), f64)> = (0..12).map(|q| ((0, q), 1.49)).collect();
    tops.extend([((4, 4), 0.6), ((4, 5), 0.6), ((5, 4), 0.4), ((5, 5), 0.4)]);
    tops.push(((8, 9), 0.9));
    let (map, occ) = map_with_tops(&rows, &tops);
    // The goal cell found by a query lies next to the 2 × 2 object; the wall row (top at robot height)
    // and the far lone cell are not it.
    let goal = (3, 5);
    let scores = vec![0.5f32; 144];
    let est = ObjectEstimate::locate(&map, &occ, &scores, goal);
    assert_eq!(est.cells, vec![(4, 4), (4, 5), (5, 4), (5, 5)]);
    // Centroid of the four cells (equal scores): between rows 4/5 and columns 4/5.
    let (cx, cz) = map.grid.cell_center_m(4, 4);
    assert!(
        (est.centre_m.0 - (cx + 0.125)).abs() < 1e-9,
        "{:?}",
        est.centre_m
    );
    assert!(
        (est.centre_m.1 - (cz + 0.125)).abs() < 1e-9,
        "{:?}",
        est.centre_m
    );
    // Top: mean of the mean (0.5) and the highest (0.6) = 0.55; aim 0.2 m below it, not below the middle.
    let top = est.top_m.unwrap();
    assert!((top - 0.55).abs() < 1e-6, "{top}");
    assert!(
        (est.aim_height_m - 0.35).abs() < 1e-6,
        "{}",
        est.aim_height_m
    );
    // Scores weigh the centroid: the top row of the object scoring 3× pulls it up by a quarter cell.
    let mut weighted = scores.clone();
    weighted[4 * 12 + 4] = 1.5;
    weighted[4 * 12 + 5] = 1.5;
    let est = ObjectEstimate::locate(&map, &occ, &weighted, goal);
    assert!(
        (est.centre_m.0 - (cx + 0.0625)).abs() < 1e-9,
        "{:?}",
        est.centre_m
    );
    // Nothing but the wall near the goal: the goal cell stands in, at the default height.
    let est = ObjectEstimate::locate(&map, &occ, &scores, (1, 10));
    assert!(est.cells.is_empty());
    assert_eq!(est.centre_cell, (1, 10));
    assert_eq!(est.aim_height_m, DEFAULT_AIM_HEIGHT_M);
}

#[test]
fn picture_marks_paths_ends_and_the_object() {
    let occ = grid(&["....", "..##", "....", "...."]);
    let path = PlannedPath {
        cells: vec![(3, 0), (2, 1), (2, 2)],
        points_m: Vec::new(),
        length_m: 0.0,
        end_cell: (2, 2),
        end_to_goal_m: 0.0,
        end_view: PlannedView {
            yaw_rad: 0.0,
            pitch_rad: 0.0,
            coverage: 0.0,
        },
    };
    let object = ObjectEstimate {
        cells: vec![(1, 2), (1, 3)],
        aim_cells: vec![((1, 3), 1.0)],
        centre_m: (0.0, 0.0),
        centre_cell: (1, 3),
        top_m: Some(0.5),
        aim_height_m: 0.3,
    };
    let img = occupancy_picture(&occ, &[(&path, Some(&object))], Some((0, 0)), 6);
    // All cells are known, so no crop: 4 × 4 cells of 6 px; x ↔ row, y ↔ column.
    assert_eq!(img.dimensions(), (24, 24));
    let at = |r: u32, q: u32| img.get_pixel(r * 6 + 3, q * 6 + 3).0;
    assert_eq!(at(3, 0), [30, 170, 60]); // start
    assert_eq!(at(2, 1), [40, 110, 230]); // path
    assert_eq!(at(2, 2), [220, 40, 40]); // end
    assert_eq!(at(1, 2), [150, 60, 190]); // object
    assert_eq!(at(1, 3), [220, 120, 255]); // its aim cell
    assert_eq!(at(0, 0), [255, 150, 0]); // robot
    assert_eq!(at(0, 3), [235, 235, 225]); // free
}

/// A 12 × 12 map with a 4 × 3 object (rows 4–7, columns 4–6, top 1.0 m), optionally a wall segment in
/// rows 5–6 of column 8, and the estimate of that object with all its cells weighing `weight`.
fn planner_scene(wall: bool, weight: f64) -> (LatentMap, Occupancy, ObjectEstimate) {
    let mut rows = vec!["............".to_string(); 12];
    let object: Vec<(usize, usize)> = (4..8).flat_map(|r| (4..7).map(move |q| (r, q))).collect();
    let mut tops: Vec<((usize, usize), f64)> = object.iter().map(|&c| (c, 1.0)).collect();
    if wall {
        tops.extend([((5, 8), 1.49), ((6, 8), 1.49)]);
    }
    for &((r, q), _) in &tops {
        rows[r].replace_range(q..q + 1, "#");
    }
    let rows: Vec<&str> = rows.iter().map(String::as_str).collect();
    let (map, occ) = map_with_tops(&rows, &tops);
    let est = ObjectEstimate {
        cells: object.clone(),
        aim_cells: object.iter().map(|&c| (c, weight)).collect(),
        centre_m: (0.0, -0.125),
        centre_cell: (5, 5),
        top_m: Some(1.0),
        aim_height_m: 0.8,
    };
    (map, occ, est)
}

#[test]
fn view_planner_sees_the_object_ahead_but_not_behind_over_or_through_a_wall() {
    // Eye between rows 5 and 6 (x = 0) in column 10 (z = 1.125 m); the object's near face at z = 0.25 m −
    // 0.0625 m (VIEW_EDGE_INSET_M: its side faces free cells), 0.9375 m ahead when facing −z (yaw 0), its
    // far face 1.5625 m ahead. A ray sees the object where it meets the near face within
    // VIEW_OBJECT_BAND_M (0.3 m) of the top, 0.25–0.55 m below the eye, or passes over the face and comes
    // down on the top before the far face. Pitched 20.5° down, the centre region's rows of rays leave
    // 31.8°, 26.2°, 20.5°, 14.8° and 9.2° down: they meet the face's plane 0.58, 0.46, 0.35 and (over the
    // top) 0.25 m below the eye, and the last comes down on the top 1.55 m ahead: all but the lowest row
    // see it.
    let (map, occ, est) = planner_scene(false, 1.0);
    let planner = ViewPlanner::new(&map, &occ, &est);
    let eye = (0.0, 1.125);
    let down = (-20.5f64).to_radians();
    assert_eq!(planner.coverage(eye, 0.0, down), 0.8);
    // With whole-cell columns the face is 0.875 m ahead and the lowest row meets it 0.54 m down: all see it.
    let mut whole = ViewPlanner::new(&map, &occ, &est);
    whole.edge_inset_m = 0.0;
    assert_eq!(whole.coverage(eye, 0.0, down), 1.0);
    // Facing away: the rays meet the floor or leave the map.
    assert_eq!(planner.coverage(eye, std::f64::consts::PI, down), 0.0);
    // Level: only the lowest row of rays (tangent 0.2 down, 5 of 25) drops below the top (0.25 m under
    // the eye) over the object, after 1.25 m (before its far face); the others pass above it.
    assert_eq!(planner.coverage(eye, 0.0, 0.0), 0.2);
    // Steeply down (−60°) the rays meet the face more than 0.5 m below the top or the floor before it.
    assert_eq!(planner.coverage(eye, 0.0, (-60f64).to_radians()), 0.0);
    // The best of the tried views: facing the bearing at the aim pitch, atan(−0.45 / 1.25) = −19.8° (aim
    // 0.8 m above the floor, centre 1.25 m away), where the rows leave 31.1°, 25.5°, 19.8°, 14.1° and 8.5°
    // down: the lowest meets the face 0.57 m down, too low, the top one comes down 1.67 m ahead, past the
    // far face. 7.5° steeper or shallower two rows miss as well, 5° to either side too, so the expected
    // coverage (the mean over the view and those eight neighbours) is 0.6 too; ties keep the smaller offset.
    let best = planner.best_view(eye);
    assert_eq!(best.yaw_rad, 0.0);
    assert!((best.pitch_rad - (-0.45f64).atan2(1.25)).abs() < 1e-12);
    assert_eq!(best.coverage, 0.6);
    // Off to the side and farther, the expected coverage is the mean over the 3 × 3 views around the best.
    let eye_off = (0.375, 1.375);
    let best = planner.best_view(eye_off);
    let (ey, ep) = VIEW_UNCERTAINTY_DEG;
    let around: Vec<f64> = [-ey, 0.0, ey]
        .iter()
        .flat_map(|dy| [-ep, 0.0, ep].map(|dp| (*dy, dp)))
        .map(|(dy, dp)| {
            let pitch = clamp_pitch(best.pitch_rad + dp.to_radians());
            planner.coverage(eye_off, best.yaw_rad + dy.to_radians(), pitch)
        })
        .collect();
    assert!(best.pitch_rad > -1.0 && best.pitch_rad < -0.15, "{best:?}");
    assert!((best.coverage - around.iter().sum::<f64>() / 9.0).abs() < 1e-12);
    assert!(around.iter().any(|&c| c != best.coverage), "{around:?}");
    // Cells weigh by the query's scores.
    let (map, occ, half) = planner_scene(false, 0.5);
    assert_eq!(
        ViewPlanner::new(&map, &occ, &half).coverage(eye, 0.0, down),
        0.4
    );
    // A wall (top at robot height) between the eye and the object hides it at any height.
    let (map, occ, est) = planner_scene(true, 1.0);
    let planner = ViewPlanner::new(&map, &occ, &est);
    assert_eq!(planner.coverage(eye, 0.0, down), 0.0);
    assert_eq!(planner.best_view(eye).coverage, 0.0);
}

#[test]
fn view_rays_pass_under_hanging_columns_and_beside_an_objects_edge() {
    // A one-cell object at (6, 6) (x, z ∈ [0, 0.25] m), 1.0 m high (0.25 m below the eye); the eye in
    // column 10 (z = 1.125 m) looking along −z, falling 0.25 m per metre: past the near face at z = 0.25 m
    // (0.22 m below the eye, over the top) it comes down on the top at z = 0.125 m, the cell's middle.
    let build = |rows: &[&str], tops: &[((usize, usize), f64)]| {
        let mut rows: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
        for &((r, q), _) in tops {
            rows[r].replace_range(q..q + 1, "#");
        }
        let rows: Vec<&str> = rows.iter().map(String::as_str).collect();
        map_with_tops(&rows, tops)
    };
    let object = ObjectEstimate {
        cells: vec![(6, 6)],
        aim_cells: vec![((6, 6), 1.0)],
        centre_m: (0.125, 0.125),
        centre_cell: (6, 6),
        top_m: Some(1.0),
        aim_height_m: 0.8,
    };
    let direction = nalgebra::Vector3::new(0.0, -0.25, -1.0).normalize();
    let empty = ["............"; 12];
    let (map, occ) = build(&empty, &[((6, 6), 1.0)]);
    let planner = ViewPlanner::new(&map, &occ, &object);
    assert_eq!(planner.ray_hit((0.125, 1.125), &direction), 1.0);
    // 0.02 m inside the cell's side: the object's edge lies somewhere inside the cell, so the side open
    // to free cells is pulled in by VIEW_EDGE_INSET_M (0.0625 m) and the ray passes beside it…
    assert_eq!(planner.ray_hit((0.02, 1.125), &direction), 0.0);
    // …which a plain cell-sized column would not.
    let mut whole = ViewPlanner::new(&map, &occ, &object);
    whole.edge_inset_m = 0.0;
    assert_eq!(whole.ray_hit((0.02, 1.125), &direction), 1.0);
    // With an obstacle cell on that side ((5, 6), x ∈ [−0.25, 0]) the side stays where the cell ends.
    let (map, occ) = build(&empty, &[((6, 6), 1.0), ((5, 6), 1.0)]);
    let planner = ViewPlanner::new(&map, &occ, &object);
    assert_eq!(planner.ray_hit((0.02, 1.125), &direction), 1.0);

    // A cabinet hanging 1.2–1.4 m above the floor in (6, 8) (z ∈ [0.5, 0.75] m): the ray crosses that
    // cell 0.09–0.16 m below the eye (1.09–1.16 m above the floor), under it, and sees the object.
    let tops = [((6, 6), 1.0), ((6, 8), 1.4)];
    let (mut map, occ) = build(&empty, &tops);
    let floor = -map.height_config.camera_height_m;
    let planner = ViewPlanner::new(&map, &occ, &object);
    // A map without obstacle bottoms (from an older lernr) takes the cabinet for a column from the floor:
    // the ray meets its face 0.24 m below its top.
    assert_eq!(planner.ray_hit((0.125, 1.125), &direction), 0.0);
    map.heights.obstacle_bottom_m[6 * 12 + 8] = (floor + 1.2) as f32;
    map.heights.obstacle_bottom_m[6 * 12 + 6] = (floor + 0.15) as f32;
    let planner = ViewPlanner::new(&map, &occ, &object);
    assert_eq!(planner.ray_hit((0.125, 1.125), &direction), 1.0);
}

#[test]
fn view_planning_ends_where_the_map_predicts_a_better_view() {
    // A small plant (2 × 2 cells, 0.4 m high) against a low table (0.75 m; the same 8-connected group of
    // obstacle cells, so it does not block the line of sight), the query scoring the plant, its goal cell
    // on the table's side.
    let mut rows = vec!["................"; 16];
    rows[7] = ".........##.....";
    rows[8] = ".......####.....";
    rows[9] = ".......####.....";
    let plant = [(8, 7), (8, 8), (9, 7), (9, 8)];
    let mut tops: Vec<((usize, usize), f64)> = plant.iter().map(|&c| (c, 0.4)).collect();
    for r in 7..10 {
        tops.extend([((r, 9), 0.75), ((r, 10), 0.75)]);
    }
    let (map, occ) = map_with_tops(&rows, &tops);
    let mut scores = vec![0.0f32; 256];
    for &((r, q), _) in &tops {
        scores[r * 16 + q] = if plant.contains(&(r, q)) { 1.0 } else { 0.01 };
    }
    let goal = (8, 11);
    let est = ObjectEstimate::locate(&map, &occ, &scores, goal);
    assert_eq!(est.cells.len(), 10);
    let planner = ViewPlanner::new(&map, &occ, &est);
    let start = map.grid.cell_center_m(1, 1);
    let end_coverage = |planning: bool| {
        let path = plan_path(&map, &occ, start, goal, &est, planning).unwrap();
        let (r, q) = path.end_cell;
        assert!(path.end_to_goal_m < 1.0);
        (
            path.end_cell,
            planner.best_view(map.grid.cell_center_m(r, q)).coverage,
        )
    };
    let (plain_end, plain) = end_coverage(false);
    let (planned_end, planned) = end_coverage(true);
    // By distance alone: the viewing-distance spot nearest the plant, (6, 10), beside the table, which
    // hides most of the plant (the centre region sees the table's top there).
    assert_eq!(plain_end, (6, 10));
    assert!(plain < 0.3, "{plain}");
    // Planned: a spot on the plant's open side, more than twice the predicted view.
    assert!(
        planned > plain + 0.3 && planned_end.1 <= 8,
        "{planned_end:?} {planned}"
    );
}

#[test]
fn pitch_looks_down_at_the_aim_point_within_limits() {
    let (map, occ) = map_with_tops(&["......"; 6], &[]);
    let est = ObjectEstimate::locate(&map, &occ, &[], (2, 2));
    // Aim 0.5 m, camera 1.25 m: 0.75 m down over 0.75 m is −45°; level with it 0; close up clamped at −60°.
    assert!((est.pitch_from(0.75, 1.25).to_degrees() + 45.0).abs() < 1e-9);
    assert_eq!(est.pitch_from(2.0, 0.5), 0.0);
    assert!((est.pitch_from(0.05, 1.25).to_degrees() + 60.0).abs() < 1e-9);
}

#[test]
fn line_of_sight_is_blocked_by_walls_but_not_by_the_object_itself() {
    // 7 × 7 cells of 0.25 m; a wall in column 3 rows 0–4, the object at (6, 6) (rows 5–6, cols 5–6).
    let occ = grid(&[
        "...#...", "...#...", "...#...", "...#...", "...#...", ".....##", ".....##",
    ]);
    let s = 7;
    // Across the wall: blocked.
    assert!(!occ.line_of_sight(2 * s, 2 * s + 6, 0.6, &[]));
    // Along row 6 towards the object: its own cells within 0.6 m of the goal do not count.
    assert!(occ.line_of_sight(6 * s, 6 * s + 6, 0.6, &[]));
    // With nothing ignored the object's first cell blocks…
    assert!(!occ.line_of_sight(6 * s, 6 * s + 6, 0.0, &[]));
    // …unless it is listed as the object looked at; the wall still blocks when only the object is.
    assert!(occ.line_of_sight(6 * s, 6 * s + 6, 0.0, &[6 * s + 5]));
    assert!(!occ.line_of_sight(2 * s, 2 * s + 6, 0.0, &[5 * s + 5, 5 * s + 6]));
}

#[test]
fn walled_in_goal_is_unreachable() {
    let occ = grid(&["..#..", "..#..", "###..", ".....", "....."]);
    let costs = occ.costs_from(0);
    assert!(costs[4].is_infinite() && costs[24].is_infinite());
    assert!(occ.shortest_path(0, 24).is_none());
}

#[test]
fn end_candidates_are_the_reachable_cells_within_a_metre_of_the_goal() {
    // The goal (2, 4) is beyond a wall from the left third; 1 m is 4 cells of 0.25 m.
    let occ = grid(&["...#....."; 9]);
    let s = 9;
    let ends = end_candidates(&occ, 4 * s + 8, (2, 4));
    let within = |c: usize| ((c / s) as f64 - 2.0).hypot((c % s) as f64 - 4.0) < 4.0;
    let expected: Vec<usize> = (0..s * s).filter(|&c| c % s > 3 && within(c)).collect();
    assert_eq!(ends, expected);
    // From the left of the wall only the cells near the goal on that side.
    let expected: Vec<usize> = (0..s * s).filter(|&c| c % s < 3 && within(c)).collect();
    assert_eq!(expected.len(), 6 + 5); // columns 2 and 1
    assert_eq!(end_candidates(&occ, 0, (2, 4)), expected);
}

#[test]
fn poses_every_step_facing_along_the_path() {
    let poses = poses_along(&[(0.0, 0.0), (0.0, -1.0)], 0.25);
    assert_eq!(poses.len(), 5);
    for (i, p) in poses.iter().enumerate() {
        assert!((p[(2, 3)] + 0.25 * i as f64).abs() < 1e-9);
        // Facing -z: yaw 0, the camera's -z axis is world -z.
        assert!((p[(2, 2)] - 1.0).abs() < 1e-9);
    }
}
