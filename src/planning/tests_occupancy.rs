//! Tests of the planning module: occupancy read from a map's height statistics, the robot-radius band and its
//! clearance costs, and the grid search against a brute-force optimum.

use super::*;
use crate::core::geometry::pose::Pose;
use crate::map::LatentMap;

/// A cell `(row, column)` and its (floor, obstacle) depth point counts.
type CellCounts = ((usize, usize), (u32, u32));

/// A `size`-cell square map of `cell_m` cells whose every cell has `default` (floor, obstacle) depth
/// points, but those listed in `counts`.
fn map_with_counts(
    size: usize,
    cell_m: f64,
    default: (u32, u32),
    counts: &[CellCounts],
) -> LatentMap {
    let mut map = LatentMap::new(
        crate::core::geometry::GridSpec::new(size, cell_m).unwrap(),
        32,
        Pose::identity(),
        crate::map::HeightConfig::default(),
    )
    .unwrap();
    let mut set = |c: usize, (f, o): (u32, u32)| {
        map.heights.floor_count[c] = f;
        map.heights.obstacle_count[c] = o;
        map.heights.point_count[c] = f + o;
    };
    for c in 0..size * size {
        set(c, default);
    }
    for &((r, q), fo) in counts {
        set(r * size + q, fo);
    }
    map
}

/// Cells `(row, column)` of `rows` holding `mark`.
fn marked(rows: &[&str], mark: char) -> Vec<bool> {
    rows.iter()
        .flat_map(|r| r.chars().map(move |c| c == mark))
        .collect()
}

/// `from_map` makes a cell an obstacle at ≥ `min_obstacle_points` obstacle points that are ≥
/// `min_obstacle_share` of its floor + obstacle points, else free with any floor point, else unknown.
#[test]
fn from_map_classifies_cells_by_obstacle_count_and_share() {
    use CellState::{Free as F, Obstacle as O, Unknown as U};
    let counts = [
        ((0, 1), (3, 0)),   // floor only: free
        ((0, 2), (0, 5)),   // 5 obstacle points, share 1: obstacle
        ((0, 3), (45, 5)),  // 5 of 50 = exactly the 0.1 share: obstacle
        ((1, 0), (46, 5)),  // 5 of 51 < 0.1: free
        ((1, 1), (0, 4)),   // 4 < 5 obstacle points, no floor: unknown
        ((1, 2), (1, 4)),   // 4 < 5 obstacle points, some floor: free
        ((1, 3), (0, 1)),   // one obstacle point, no floor: unknown
        ((2, 0), (1, 0)),   // a single floor point: free
        ((2, 1), (90, 10)), // 10 of 100 = 0.1: obstacle
        ((2, 2), (91, 10)), // 10 of 101: free
        ((3, 3), (0, 200)), // obstacle
    ];
    let map = map_with_counts(4, 0.25, (0, 0), &counts);
    let occ = Occupancy::from_map(&map, OccupancyConfig::default());
    #[rustfmt::skip]
    let expected = vec![
        U, F, O, O,
        F, U, F, U,
        F, O, F, U,
        U, U, U, O,
    ];
    assert_eq!(occ.state, expected);
    assert_eq!(
        occ.traversable,
        expected.iter().map(|c| *c == F).collect::<Vec<_>>()
    );
    assert_eq!((occ.size_cells, occ.cell_size_m), (4, 0.25));
    assert_eq!(occ.config, OccupancyConfig::default());
    // One point is enough, but it takes half the points: (45, 5) and (46, 5) turn free, (0, 4), (1, 4)
    // and (0, 1) obstacles, (90, 10) and (91, 10) free.
    let config = OccupancyConfig {
        min_obstacle_points: 1,
        min_obstacle_share: 0.5,
        ..OccupancyConfig::default()
    };
    let occ = Occupancy::from_map(&map, config);
    #[rustfmt::skip]
    let expected = vec![
        U, F, O, F,
        F, O, O, O,
        F, F, F, U,
        U, U, U, O,
    ];
    assert_eq!(occ.state, expected);
}

/// `from_map` marks as near an obstacle exactly the cells whose edge gap to an obstacle cell,
/// `hypot(max(|dr| − 1, 0), max(|dq| − 1, 0))` cells, is below the robot radius (clipped at the map edge).
#[test]
fn from_map_marks_cells_within_the_robot_radius_of_obstacles() {
    // Floor everywhere, obstacles at (0, 0) (a corner: clipped) and (5, 5); 0.25 m cells.
    let map = map_with_counts(10, 0.25, (20, 0), &[((0, 0), (0, 20)), ((5, 5), (0, 20))]);
    let near = |radius_m: f64| {
        let config = OccupancyConfig {
            robot_radius_m: radius_m,
            ..OccupancyConfig::default()
        };
        Occupancy::from_map(&map, config).near_obstacle
    };
    // 0.2 m = 0.8 cells: the obstacle and its 8 neighbours (gap 0).
    let r02 = [
        "nn........",
        "nn........",
        "..........",
        "..........",
        "....nnn...",
        "....nnn...",
        "....nnn...",
        "..........",
        "..........",
        "..........",
    ];
    assert_eq!(near(0.2), marked(&r02, 'n'));
    // 0.3 m = 1.2 cells: also two cells straight out and knight's moves (gap 1), not the 2-2 diagonals
    // (gap √2).
    let r03 = [
        "nnn.......",
        "nnn.......",
        "nn........",
        "....nnn...",
        "...nnnnn..",
        "...nnnnn..",
        "...nnnnn..",
        "....nnn...",
        "..........",
        "..........",
    ];
    assert_eq!(near(0.3), marked(&r03, 'n'));
    // 0.55 m = 2.2 cells (reach 3): gap 2 at 3 straight out or (3, 1), √2 at (2, 2), not √5 at (3, 2).
    let r055 = [
        "nnnn......",
        "nnnn......",
        "nnn.nnn...",
        "nn.nnnnn..",
        "..nnnnnnn.",
        "..nnnnnnn.",
        "..nnnnnnn.",
        "...nnnnn..",
        "....nnn...",
        "..........",
    ];
    assert_eq!(near(0.55), marked(&r055, 'n'));
    // Near cells stay traversable (clearance is a cost, not a wall).
    let occ = Occupancy::from_map(&map, OccupancyConfig::default());
    assert!(occ.traversable[4 * 10 + 4] && occ.near_obstacle[4 * 10 + 4]);
    assert!(!occ.traversable[5 * 10 + 5]);
}

/// Entering a cell near an obstacle costs [`NEAR_OBSTACLE_COST`] times the step: path costs from
/// `costs_from` on a map built by `from_map` equal hand sums at 0.2 m and 0.3 m robot radius.
#[test]
fn clearance_cost_multiplies_steps_into_cells_near_obstacles() {
    let map = map_with_counts(10, 0.25, (20, 0), &[((5, 5), (0, 20))]);
    let costs = |radius_m: f64| {
        let config = OccupancyConfig {
            robot_radius_m: radius_m,
            ..OccupancyConfig::default()
        };
        Occupancy::from_map(&map, config).costs_from(5 * 10)
    };
    let at = |c: &[f64], r: usize, q: usize| c[r * 10 + q];
    let r2 = std::f64::consts::SQRT_2;
    let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
    // 1.2 cells: (5, 3), (4, 3) and (5, 4) are near (gap 1, 1, 0), (5, 2), (4, 2) and (3, 3) are not.
    let c = costs(0.3);
    assert!(close(at(&c, 5, 1), 1.0));
    assert!(close(at(&c, 5, 2), 2.0));
    assert!(close(at(&c, 5, 3), 2.0 + 4.0));
    // (5, 0) → (4, 1) → (4, 2) → (4, 3): √2 + 1 + 4.
    assert!(close(at(&c, 4, 3), r2 + 1.0 + 4.0), "{}", at(&c, 4, 3));
    // (5, 3) → (5, 4): 6 + 4 (the diagonal from (4, 3), 5 + √2 + 4√2, is dearer).
    assert!(close(at(&c, 5, 4), 10.0), "{}", at(&c, 5, 4));
    // (3, 3) is a corner of the 5 × 5 box, not near: √2 + √2 + 1.
    assert!(close(at(&c, 3, 3), 2.0 * r2 + 1.0), "{}", at(&c, 3, 3));
    assert!(at(&c, 5, 5).is_infinite());
    // 0.8 cells: only the 8 neighbours of (5, 5) are near; (5, 3) costs 3, (5, 4) 3 + 4.
    let c = costs(0.2);
    assert!(close(at(&c, 5, 3), 3.0));
    assert!(close(at(&c, 5, 4), 7.0));
    assert!(close(at(&c, 4, 3), 2.0 + r2), "{}", at(&c, 4, 3));
    // (4, 4) from (4, 3) (not near now): 2 + √2 + 4, cheaper than diagonally from (3, 3), 1 + 2√2 + 4√2.
    assert!(close(at(&c, 4, 4), 6.0 + r2), "{}", at(&c, 4, 4));
}

/// Minimal 64-bit LCG (Knuth's MMIX constants) for reproducible random grids.
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 33
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// A random `s` × `s` occupancy: about 25 % obstacles, 10 % unknown, the rest free, a third of all
/// cells flagged near an obstacle at random.
fn random_occupancy(rng: &mut Lcg, s: usize) -> Occupancy {
    let state: Vec<CellState> = (0..s * s)
        .map(|_| match rng.below(20) {
            0..=4 => CellState::Obstacle,
            5 | 6 => CellState::Unknown,
            _ => CellState::Free,
        })
        .collect();
    Occupancy {
        size_cells: s,
        cell_size_m: 0.25,
        traversable: state.iter().map(|c| *c == CellState::Free).collect(),
        near_obstacle: (0..s * s).map(|_| rng.below(3) == 0).collect(),
        state,
        config: OccupancyConfig::default(),
    }
}

/// The documented move rule, written out independently: a step to one of the 8 neighbours, into a
/// traversable cell, a diagonal one only when neither cell it cuts past is an obstacle; it costs 1 or √2,
/// times NEAR_OBSTACLE_COST into a cell near an obstacle. None: not a move.
fn reference_step(occ: &Occupancy, a: usize, b: usize) -> Option<f64> {
    let s = occ.size_cells as i64;
    let (ra, qa) = (a as i64 / s, a as i64 % s);
    let (rb, qb) = (b as i64 / s, b as i64 % s);
    let (dr, dq) = (rb - ra, qb - qa);
    if a == b || dr.abs() > 1 || dq.abs() > 1 || !occ.traversable[b] {
        return None;
    }
    let diagonal = dr != 0 && dq != 0;
    if diagonal
        && (occ.state[(ra * s + qb) as usize] == CellState::Obstacle
            || occ.state[(rb * s + qa) as usize] == CellState::Obstacle)
    {
        return None;
    }
    let length = if diagonal { 2f64.sqrt() } else { 1.0 };
    Some(if occ.near_obstacle[b] {
        length * NEAR_OBSTACLE_COST
    } else {
        length
    })
}

/// Bellman-Ford over [`reference_step`]: the optimal cost from `start` to every cell.
fn reference_costs(occ: &Occupancy, start: usize) -> Vec<f64> {
    let n = occ.size_cells * occ.size_cells;
    let mut cost = vec![f64::INFINITY; n];
    if !occ.traversable[start] {
        return cost;
    }
    cost[start] = 0.0;
    for _ in 0..n {
        let mut changed = false;
        for a in 0..n {
            if cost[a].is_infinite() {
                continue;
            }
            for b in 0..n {
                if let Some(step) = reference_step(occ, a, b) {
                    if cost[a] + step < cost[b] - 1e-12 {
                        cost[b] = cost[a] + step;
                        changed = true;
                    }
                }
            }
        }
        if !changed {
            break;
        }
    }
    cost
}

/// On 40 seeded random grids, `shortest_path` returns, for every start and goal, a path of allowed moves
/// (start first, goal last, no blocked cell) whose cost is the brute-force optimum to 1e-9, None exactly
/// where the goal is unreachable; `costs_from` equals the brute-force costs everywhere.
#[test]
fn astar_and_dijkstra_match_a_brute_force_optimum_on_random_grids() {
    let mut rng = Lcg(0x5eed_1234);
    let (mut reachable, mut unreachable, mut detours) = (0usize, 0usize, 0usize);
    for _grid in 0..40 {
        let s = 3 + rng.below(10) as usize;
        let occ = random_occupancy(&mut rng, s);
        let starts: Vec<usize> = (0..4).map(|_| rng.below((s * s) as u64) as usize).collect();
        for &start in &starts {
            let reference = reference_costs(&occ, start);
            let dijkstra = occ.costs_from(start);
            for c in 0..s * s {
                assert!(
                    (reference[c].is_infinite() && dijkstra[c].is_infinite())
                        || (reference[c] - dijkstra[c]).abs() < 1e-9,
                    "costs_from {start} → {c}: {} vs {}",
                    dijkstra[c],
                    reference[c]
                );
            }
            for (goal, &optimum) in reference.iter().enumerate() {
                let path = occ.shortest_path(start, goal);
                if optimum.is_infinite() {
                    assert!(path.is_none(), "{start} → {goal}: {path:?}");
                    unreachable += 1;
                    continue;
                }
                let path = path.unwrap_or_else(|| panic!("{start} → {goal} reachable"));
                assert_eq!(path.first(), Some(&start));
                assert_eq!(path.last(), Some(&goal));
                assert!(path.iter().all(|&c| occ.traversable[c]));
                let cost: f64 = path
                    .windows(2)
                    .map(|w| {
                        reference_step(&occ, w[0], w[1])
                            .unwrap_or_else(|| panic!("{:?} is not a move", w))
                    })
                    .sum();
                assert!(
                    (cost - optimum).abs() < 1e-9,
                    "{start} → {goal}: {cost} vs optimum {optimum}: {path:?}",
                );
                let (dr, dq) = (
                    (start / s).abs_diff(goal / s) as f64,
                    (start % s).abs_diff(goal % s) as f64,
                );
                let octile = dr.max(dq) + (2f64.sqrt() - 1.0) * dr.min(dq);
                detours += (optimum > octile + 1e-9) as usize;
                reachable += 1;
            }
        }
    }
    // The grids exercise every case: unreachable goals, straight runs and costlier-than-octile optima.
    assert!(
        reachable > 500 && unreachable > 500 && detours > 300,
        "{reachable} {unreachable} {detours}"
    );
}

#[test]
fn routes_reach_free_connected_cells_and_say_why_others_cannot_be_reached() {
    // Floor everywhere on 10 x 10 cells of 0.25 m, a wall along column 6, one cell never seen at (8, 2).
    let wall: Vec<CellCounts> = (0..10).map(|r| ((r, 6), (0, 20))).collect();
    let mut counts = wall.clone();
    counts.push(((8, 2), (0, 0)));
    let map = map_with_counts(10, 0.25, (20, 0), &counts);
    let occupancy = Occupancy::from_map(
        &map,
        OccupancyConfig {
            robot_radius_m: 0.0,
            ..OccupancyConfig::default()
        },
    );
    let centre = |r: usize, q: usize| map.grid.cell_center_m(r, q);
    let route = route_to_cell(&map, &occupancy, centre(2, 1), (2, 4)).unwrap();
    assert_eq!(route.cells.first(), Some(&(2, 1)));
    assert_eq!(route.cells.last(), Some(&(2, 4)));
    assert!((route.length_m - 0.75).abs() < 1e-9, "{}", route.length_m);
    assert_eq!(route.points_m.len(), route.cells.len());
    let why = |goal: (usize, usize)| match route_to_cell(&map, &occupancy, centre(2, 1), goal) {
        Err(crate::Error::Unreachable(msg)) => msg,
        other => panic!("{goal:?}: {other:?}"),
    };
    assert!(why((2, 8)).contains("not connected"), "{}", why((2, 8)));
    assert!(why((4, 6)).contains("obstacle"));
    assert!(why((8, 2)).contains("never observed"));
    assert!(why((10, 0)).contains("outside"));
}
