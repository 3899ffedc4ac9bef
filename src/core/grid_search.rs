//! The one grid search of lernr, used by the planner ([`crate::planning::Occupancy`]) and by the simulator's
//! walks ([`crate::sim::walkable::WalkableGrid`]): A* from a cell to a cell, and Dijkstra's costs from a cell
//! to all, over the cells of a grid numbered row-major, with the moves and step costs the caller's
//! `neighbours` gives.
//!
//! Both orders of the open set are deterministic: entries are taken by priority, ties by the lower cell index.
//! [`Priority::Millicells`] rounds priorities to 1/1000 cell first, so that costs that differ only by the
//! order their steps were summed in tie (the planner); [`Priority::Exact`] keeps them apart (the simulator,
//! whose recorded walks depend on it).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// The eight moves of an 8-connected grid `(row, column)` in the order both searches try them: the four
/// sides, then the four diagonals.
pub(crate) const MOVES_8: [(i64, i64); 8] = [
    (-1, 0),
    (1, 0),
    (0, -1),
    (0, 1),
    (-1, -1),
    (-1, 1),
    (1, -1),
    (1, 1),
];

/// Octile distance between two cells `(row, column)`, in cells: the length of the shortest 8-connected path
/// on an empty grid (an admissible, consistent A* heuristic for step costs 1 and √2).
///
/// ```
/// use lernr::core::grid_search::octile_distance;
/// assert_eq!(octile_distance((0, 0), (0, 3)), 3.0); // three straight steps
/// assert_eq!(octile_distance((0, 0), (2, 3)), 1.0 + 2.0 * 2f64.sqrt()); // two diagonals and one straight
/// ```
pub fn octile_distance(a: (usize, usize), b: (usize, usize)) -> f64 {
    let dr = (a.0 as f64 - b.0 as f64).abs();
    let dq = (a.1 as f64 - b.1 as f64).abs();
    dr.max(dq) + (std::f64::consts::SQRT_2 - 1.0) * dr.min(dq)
}

/// How the open set orders its entries (ties always by the lower cell index).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Priority {
    /// By the exact priority (costs are non-negative, so their bit patterns order as the numbers do).
    Exact,
    /// By the priority rounded to 1/1000 cell.
    Millicells,
}

impl Priority {
    fn key(self, f: f64) -> u64 {
        match self {
            Priority::Exact => f.to_bits(),
            Priority::Millicells => (f * 1000.0).round() as u64,
        }
    }
}

/// How a search walks a grid of `cells` cells: the moves from a cell, and when a new cost improves an old one.
pub(crate) struct GridSearch<N, I> {
    /// Number of cells (indices `0..cells`).
    pub cells: usize,
    /// `neighbours(cell, push)` calls `push(next, step_cost)` for every move from `cell`, in a fixed order.
    pub neighbours: N,
    /// `improves(new, old)`: whether a path of cost `new` replaces one of cost `old` (a small tolerance keeps
    /// the first of two equal paths).
    pub improves: I,
    pub priority: Priority,
}

impl<N, I> GridSearch<N, I>
where
    N: Fn(usize, &mut dyn FnMut(usize, f64)),
    I: Fn(f64, f64) -> bool,
{
    /// Shortest path from `start` to `goal` (cells, both included) by A* with `heuristic(cell)` (admissible:
    /// never above the true remaining cost); `None` when `goal` cannot be reached. `start` and `goal` must be
    /// cells the caller may stand on.
    pub(crate) fn astar(
        &self,
        start: usize,
        goal: usize,
        heuristic: impl Fn(usize) -> f64,
    ) -> Option<Vec<usize>> {
        let mut best = vec![f64::INFINITY; self.cells];
        let mut parent = vec![usize::MAX; self.cells];
        let mut open = BinaryHeap::new();
        best[start] = 0.0;
        open.push(Reverse((self.priority.key(heuristic(start)), start)));
        while let Some(Reverse((_, c))) = open.pop() {
            if c == goal {
                let mut path = vec![goal];
                let mut k = goal;
                while k != start {
                    k = parent[k];
                    path.push(k);
                }
                path.reverse();
                return Some(path);
            }
            (self.neighbours)(c, &mut |nb, step| {
                let g = best[c] + step;
                if (self.improves)(g, best[nb]) {
                    best[nb] = g;
                    parent[nb] = c;
                    open.push(Reverse((self.priority.key(g + heuristic(nb)), nb)));
                }
            });
        }
        None
    }

    /// Cost of the cheapest path from `start` to every cell (Dijkstra; infinite where unreachable).
    pub(crate) fn costs_from(&self, start: usize) -> Vec<f64> {
        let mut cost = vec![f64::INFINITY; self.cells];
        let mut open = BinaryHeap::new();
        cost[start] = 0.0;
        open.push(Reverse((self.priority.key(0.0), start)));
        while let Some(Reverse((k, c))) = open.pop() {
            if k > self.priority.key(cost[c]) {
                continue; // a stale entry: c was reached more cheaply since
            }
            (self.neighbours)(c, &mut |nb, step| {
                let g = cost[c] + step;
                if (self.improves)(g, cost[nb]) {
                    cost[nb] = g;
                    open.push(Reverse((self.priority.key(g), nb)));
                }
            });
        }
        cost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 5 × 5 grid with a wall in column 2 (rows 0..=3): the path goes round its open end.
    #[test]
    fn astar_goes_round_a_wall_and_dijkstra_agrees() {
        let s = 5usize;
        let blocked = |c: usize| c % s == 2 && c / s <= 3;
        let search = GridSearch {
            cells: s * s,
            neighbours: |c: usize, push: &mut dyn FnMut(usize, f64)| {
                let (r, q) = ((c / s) as i64, (c % s) as i64);
                for (dr, dq) in MOVES_8 {
                    let (rr, qq) = (r + dr, q + dq);
                    if rr < 0 || qq < 0 || rr >= s as i64 || qq >= s as i64 {
                        continue;
                    }
                    let n = (rr * s as i64 + qq) as usize;
                    if !blocked(n) {
                        push(
                            n,
                            if dr != 0 && dq != 0 {
                                std::f64::consts::SQRT_2
                            } else {
                                1.0
                            },
                        );
                    }
                }
            },
            improves: |new: f64, old: f64| new + 1e-9 < old,
            priority: Priority::Millicells,
        };
        let (start, goal) = (0, 4); // (0, 0) to (0, 4)
        let path = search
            .astar(start, goal, |c| octile_distance((c / s, c % s), (0, 4)))
            .unwrap();
        assert_eq!(path.first(), Some(&start));
        assert_eq!(path.last(), Some(&goal));
        assert!(path.iter().all(|&c| !blocked(c)));
        assert!(path.contains(&22), "through the gap at (4, 2): {path:?}");
        let length: f64 = path
            .windows(2)
            .map(|w| {
                if w[0] / s != w[1] / s && w[0] % s != w[1] % s {
                    2f64.sqrt()
                } else {
                    1.0
                }
            })
            .sum();
        // Through (4, 2): octile((0, 0), (4, 2)) + octile((4, 2), (0, 4)) = 2 · (2 + 2√2).
        let by_hand = 4.0 + 4.0 * 2f64.sqrt();
        assert!((length - by_hand).abs() < 1e-9, "{length} vs {by_hand}");
        assert!((search.costs_from(start)[goal] - by_hand).abs() < 1e-9);
        assert!(
            search.costs_from(start)[12].is_infinite(),
            "a wall cell is never reached"
        );
    }

    #[test]
    fn octile_distance_by_hand() {
        assert_eq!(octile_distance((0, 0), (0, 3)), 3.0);
        assert!((octile_distance((0, 0), (2, 3)) - (1.0 + 2.0 * 2f64.sqrt())).abs() < 1e-12);
        assert_eq!(octile_distance((4, 4), (4, 4)), 0.0);
    }
}
