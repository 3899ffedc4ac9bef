//! Tests of the evaluation: scoring by hand, the oracle on hand-made frames, the report's tables.

use super::*;
use crate::sim::layout::PlacedObject;

fn rect(x0: f64, z0: f64, x1: f64, z1: f64) -> Rect {
    Rect::new(x0, z0, x1, z1)
}

#[test]
fn distance_inside_on_border_and_far() {
    let r = rect(0.0, 0.0, 2.0, 1.0);
    assert_eq!(distance_to_rect([1.0, 0.5], &r), 0.0);
    assert_eq!(distance_to_rect([2.0, 0.5], &r), 0.0);
    assert!((distance_to_rect([5.0, 0.5], &r) - 3.0).abs() < 1e-12);
    // Diagonal from the corner (2, 1): (3, 4) away → 5 m.
    assert!((distance_to_rect([5.0, 5.0], &r) - 5.0).abs() < 1e-12);
}

#[test]
fn official_metric_by_hand() {
    let fp = [rect(0.0, 0.0, 1.0, 1.0)];
    // Inside the object and inside the 1 m dilation: d = 0, success, DTS 0.
    assert_eq!(score_goal([0.5, 0.5], &fp).distance_m, 0.0);
    let s = score_goal([1.8, 0.5], &fp);
    assert_eq!((s.distance_m, s.success, s.dts_m), (0.0, true, 0.0));
    // 1.5 m from the object: d = 0.5, success, DTS 0.
    let s = score_goal([2.5, 0.5], &fp);
    assert!((s.distance_m - 0.5).abs() < 1e-12 && s.success && s.dts_m == 0.0);
    // Exactly 2 m from the object: d = 1.0 is not < 1.0 → failure, DTS 0.
    let s = score_goal([3.0, 0.5], &fp);
    assert!(!s.success && s.dts_m.abs() < 1e-12);
    // 4.5 m away: d = 3.5, DTS 2.5.
    let s = score_goal([5.5, 0.5], &fp);
    assert!(!s.success && (s.dts_m - 2.5).abs() < 1e-12);
}

#[test]
fn nearest_of_several_instances_counts() {
    let fps = [rect(0.0, 0.0, 1.0, 1.0), rect(10.0, 0.0, 11.0, 1.0)];
    let s = score_goal([8.5, 0.5], &fps);
    assert!((s.distance_m - 0.5).abs() < 1e-12 && s.success);
    assert_eq!(score_goal([0.0, 0.0], &[]).distance_m, f64::INFINITY);
}

#[test]
fn summaries_average_episodes() {
    let ep = |success, dts_m, at: [bool; 4]| Episode {
        seed: 0,
        class: ObjectClass::Chair,
        method: Method::Map,
        goal_xz: Some([0.0, 0.0]),
        class_observed: true,
        score: GoalScore {
            distance_m: dts_m + 1.0,
            success,
            dts_m,
        },
        success_at: at,
    };
    let eps = [
        ep(true, 0.0, [true; 4]),
        ep(false, 2.0, [false, false, true, true]),
    ];
    let s = summarize(&eps);
    assert_eq!(s.episodes, 2);
    assert_eq!(s.success, 0.5);
    assert_eq!(s.dts_m, 1.0);
    assert_eq!(s.success_at, [0.5, 0.5, 1.0, 1.0]);
}

fn object(
    instance_id: u16,
    class: ObjectClass,
    center: [f64; 2],
    size_m: [f64; 3],
) -> PlacedObject {
    PlacedObject {
        instance_id,
        class,
        model: 0,
        room: 0,
        center,
        elevation_m: 0.0,
        size_m,
        stretch: [1.0; 3],
        yaw_quarters: 0,
        on: None,
    }
}

/// The oracle picks the cell where the class has the largest share of object pixels (not the most pixels),
/// ties to the larger count; cells without the class never.
#[test]
fn oracle_cell_takes_the_largest_share_of_the_class() {
    // Labels [chair, table]: cell 0 has most chair pixels but a share of 0.5; cell 2 is all chair.
    let counts = vec![vec![10, 10], vec![0, 7], vec![3, 0], vec![1, 0], vec![0, 0]];
    assert_eq!(oracle_cell(&counts, 0), Some(2));
    assert_eq!(oracle_cell(&counts, 1), Some(1));
    assert_eq!(oracle_cell(&[vec![0, 4], vec![0, 0]], 0), None);
}

/// `success_at[i]` is whether one of the first `CANDIDATE_COUNTS[i]` goals succeeds.
#[test]
fn success_at_looks_at_the_first_n_candidates() {
    let goal = |success| GoalScore {
        distance_m: 0.0,
        success,
        dts_m: 0.0,
    };
    assert_eq!(CANDIDATE_COUNTS, [1, 2, 3, 5]);
    let at = |ok: &[bool]| success_at(&ok.iter().map(|&s| goal(s)).collect::<Vec<_>>());
    assert_eq!(at(&[true]), [true; 4]);
    assert_eq!(at(&[false, true]), [false, true, true, true]);
    assert_eq!(
        at(&[false, false, false, false, true]),
        [false, false, false, true]
    );
    assert_eq!(at(&[false, false, false, false, false, true]), [false; 4]);
    assert_eq!(at(&[false, false, true, true]), [false, false, true, true]);
}

/// The oracle's inputs on a hand-made frame: `oracle_counts` puts each object pixel's class (instance
/// id − 1 into the layout) in the cell its depth point lands in, counts floor, wall and unknown-id pixels
/// only in the total and skips pixels without depth or outside the map; the class's cell, taken to the
/// world by `world_xz_of_cell` (a rotated, shifted map frame), lies on the object and scores as success.
#[test]
fn oracle_counts_the_instance_pixels_and_its_cell_lands_on_the_object() {
    use crate::sim::raster::ID_WALL;
    // Map: 16 × 16 cells of 0.5 m; map (x, z) → world (10 + z, 5 − x) (a quarter turn, then a shift).
    let map_to_world =
        crate::core::geometry::pose::yaw_pose(10.0, 0.0, 5.0, std::f64::consts::FRAC_PI_2);
    let map = LatentMap::new(
        GridSpec::new(16, 0.5).unwrap(),
        8,
        map_to_world,
        HeightConfig::default(),
    )
    .unwrap();
    // Cell (8, 5) has centre map (0.25, −1.25), world (8.75, 4.75): the chair's centre; cell (0, 0)
    // map (−3.75, −3.75), world (6.25, 8.75): the table's.
    let chair = object(1, ObjectClass::Chair, [8.75, 4.75], [0.4, 0.8, 0.4]);
    let table = object(2, ObjectClass::DiningTable, [6.25, 8.75], [1.0, 0.75, 0.6]);
    let sim = Simulation {
        config: SimConfig {
            width_px: 8,
            height_px: 8,
            ..SimConfig::default()
        },
        vocabulary: Default::default(),
        layout: Layout {
            seed: 0,
            split: Split::Eval,
            size_m: [20.0, 20.0],
            wall_height_m: 2.5,
            rooms: Vec::new(),
            doors: Vec::new(),
            walls: Vec::new(),
            objects: vec![chair, table],
        },
        grid: crate::sim::walkable::WalkableGrid {
            cell_m: 0.25,
            robot_radius_m: 0.2,
            rows: 0,
            cols: 0,
            free: Vec::new(),
        },
        states: Vec::new(),
        world: Default::default(),
        texture_credits: Vec::new(),
    };
    // The camera at the map origin, axes as the map's: pixel (u, v) at depth d lands on map
    // x = (u − 4) / 4 · d, z = −d (8 × 8 px, f = 4), so cell row ⌊2x + 8⌋, column ⌊2z + 8⌋.
    let (mut depth, mut instance) = (vec![0f32; 64], vec![ID_NONE; 64]);
    let mut px = |u: usize, v: usize, d: f32, id: u16| {
        depth[v * 8 + u] = d;
        instance[v * 8 + u] = id;
    };
    for v in 3..6 {
        px(5, v, 1.2, 1); // chair: x = 0.3, z = −1.2 → cell (8, 5)
    }
    px(5, 6, 1.2, ID_FLOOR); // floor in the same cell: total only
    px(5, 7, 1.2, ID_WALL); // wall in the same cell: total only
    px(0, 4, 3.8, 2); // table: x = z = −3.8 → cell (0, 0)
    px(2, 4, 1.2, 5); // no such object: x = −0.6, z = −1.2 → cell (6, 5), total only
    px(6, 4, 0.0, 1); // no depth: nothing
    px(7, 4, 10.0, 1); // beyond the map (z = −10): nothing
    let frame = RenderedFrame {
        width: 8,
        height: 8,
        rgb: vec![[0.0; 3]; 64],
        depth_m: depth,
        instance,
    };
    let (counts, total) = oracle_counts(&map, &sim, &[frame], &[map_to_world]);
    let chair_k = 0;
    let table_k = ObjectClass::ALL
        .iter()
        .position(|c| *c == ObjectClass::DiningTable)
        .unwrap();
    let (chair_cell, table_cell, odd_cell) = (8 * 16 + 5, 0, 6 * 16 + 5);
    for c in 0..256 {
        let mut expected = vec![0u32; ObjectClass::ALL.len()];
        let expected_total = match c {
            _ if c == chair_cell => {
                expected[chair_k] = 3;
                5
            }
            _ if c == table_cell => {
                expected[table_k] = 1;
                1
            }
            _ if c == odd_cell => 1,
            _ => 0,
        };
        assert_eq!(counts[c], expected, "cell {c}");
        assert_eq!(total[c], expected_total, "cell {c}");
    }
    // The oracle goal for the chair: its only cell, which lies inside the chair; the table's cell does not
    // find the chair, nor would the cell's map-frame position taken for a world one.
    let chairs = class_footprints(&sim.layout, ObjectClass::Chair);
    let goal = world_xz_of_cell(&map, chair_cell);
    assert!(
        (goal[0] - 8.75).abs() < 1e-9 && (goal[1] - 4.75).abs() < 1e-9,
        "{goal:?}"
    );
    let s = score_goal(goal, &chairs);
    assert!(s.success && s.distance_m == 0.0 && s.dts_m == 0.0, "{s:?}");
    let table_goal = world_xz_of_cell(&map, table_cell);
    assert!((table_goal[0] - 6.25).abs() < 1e-9 && (table_goal[1] - 8.75).abs() < 1e-9);
    assert!(!score_goal(table_goal, &chairs).success);
    assert!(
        score_goal(
            table_goal,
            &class_footprints(&sim.layout, ObjectClass::DiningTable)
        )
        .success
    );
    assert!(!score_goal([0.25, -1.25], &chairs).success);
}

/// `summarize` and `EvalReport::new` turn per-episode `success_at` flags (first success at rank 1, 2,
/// 3, 4 or 5 of N ∈ {1, 2, 3, 5}, none, two successes) into the hand-computed fractions overall, per
/// class and per scene, and the report's ambiguity table prints them for the map methods only.
#[test]
fn success_at_fractions_follow_the_first_successful_rank() {
    // A 1 m chair at the origin: inside succeeds, 4 m off d = 3 (DTS 2), 6 m off d = 5 (DTS 4).
    let fp = [rect(0.0, 0.0, 1.0, 1.0)];
    let (hit, miss, far) = ([0.5, 0.5], [5.0, 0.5], [7.0, 0.5]);
    // Flags of a candidate list whose first success is at `rank` (1-based; 0: none) for N = 1, 2, 3, 5.
    let flags = |rank: usize| -> [bool; 4] {
        match rank {
            0 => [false; 4],
            1 => [true; 4],
            2 => [false, true, true, true],
            3 => [false, false, true, true],
            4 | 5 => [false, false, false, true],
            _ => unreachable!(),
        }
    };
    let ep = |seed, class, method, first: [f64; 2], rank| Episode {
        seed,
        class,
        method,
        goal_xz: Some(first),
        class_observed: true,
        score: score_goal(first, &fp),
        success_at: flags(rank),
    };
    use ObjectClass::{Bed, Chair};
    let scene = |seed, episodes| SceneResult {
        seed,
        frames: 1,
        objects: 2,
        classes: vec![Chair, Bed],
        episodes,
        seconds: 0.0,
        heatmaps: Vec::new(),
        map: None,
        layout: None,
    };
    let scenes = vec![
        scene(
            1,
            vec![
                ep(1, Chair, Method::Map, hit, 1),
                ep(1, Bed, Method::Map, miss, 3),
                ep(1, Chair, Method::MapNoNegatives, miss, 2),
                ep(1, Chair, Method::RandomCell, hit, 1),
            ],
        ),
        scene(
            2,
            vec![
                ep(2, Chair, Method::Map, miss, 5),
                ep(2, Bed, Method::Map, far, 0),
                // Candidates 2 and 3 both succeed: the first success counts.
                ep(2, Chair, Method::Map, miss, 2),
                ep(2, Bed, Method::MapNoNegatives, miss, 4),
            ],
        ),
    ];
    let cfg = EvalConfig {
        scenes: 2,
        first_seed: 1,
        split: Split::Eval,
        frames: 1,
        vl_mode: VlMode::Dense,
        negatives: vec!["things".into()],
        score: ScoreMode::Joint,
        grid: GridSpec::default(),
        batch: 1,
    };
    let report = EvalReport::new(&cfg, "test", scenes, 0.0);
    let overall = |m: Method| report.overall.iter().find(|(mm, _)| *mm == m).unwrap().1;
    let map = overall(Method::Map);
    assert_eq!(map.episodes, 5);
    assert_eq!(map.success, 0.2);
    // DTS: 0, 2, 2, 4, 2 over 5.
    assert_eq!(map.dts_m, 2.0);
    assert_eq!(map.success_at, [0.2, 0.4, 0.6, 0.8]);
    let cosine = overall(Method::MapNoNegatives);
    assert_eq!((cosine.episodes, cosine.success), (2, 0.0));
    assert_eq!(cosine.success_at, [0.0, 0.5, 0.5, 1.0]);
    assert_eq!(overall(Method::RandomCell).success_at, [1.0; 4]);
    assert_eq!(overall(Method::Oracle), Summary::default());
    let per_class = |c: ObjectClass| {
        report
            .per_class
            .iter()
            .find(|(m, cc, _)| *m == Method::Map && *cc == c)
            .unwrap()
            .2
    };
    let third = 1.0 / 3.0;
    assert_eq!(per_class(Chair).episodes, 3);
    assert_eq!(
        per_class(Chair).success_at,
        [third, 2.0 / 3.0, 2.0 / 3.0, 1.0]
    );
    assert_eq!(per_class(Chair).dts_m, 4.0 / 3.0);
    assert_eq!(per_class(Bed).success_at, [0.0, 0.0, 0.5, 0.5]);
    assert_eq!(per_class(Bed).dts_m, 3.0);
    let per_scene = |seed: u64| {
        report
            .per_scene
            .iter()
            .find(|(m, s, _)| *m == Method::Map && *s == seed)
            .unwrap()
            .2
    };
    assert_eq!(per_scene(1).success_at, [0.5, 0.5, 1.0, 1.0]);
    assert_eq!(per_scene(2).success_at, [0.0, third, third, 2.0 / 3.0]);
    let md = report.markdown();
    let ambiguity = md
        .split("## Ambiguity")
        .nth(1)
        .and_then(|t| t.split("## Per class").next())
        .unwrap();
    assert!(
        ambiguity.contains("| map (model's score, negatives) | 0.200 | 0.400 | 0.600 | 0.800 |"),
        "{ambiguity}"
    );
    assert!(
        ambiguity.contains("| map, cosine (no negatives) | 0.000 | 0.500 | 0.500 | 1.000 |"),
        "{ambiguity}"
    );
    assert!(
        !ambiguity.contains(Method::RandomCell.name()),
        "{ambiguity}"
    );
}
