//! Exploration walks like Le-RNR-Map's map creation: look around, then repeatedly pick a random navigable
//! goal in another room and follow the shortest path there in small forward steps and turns, recording a
//! frame after every action.

use serde::Serialize;

use crate::core::geometry::pose::{yaw_pose, Pose};

use super::layout::{Layout, Rect, RoomKind};
use super::walkable::WalkableGrid;
use crate::core::rng::SimRng;

/// Walk settings.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct WalkConfig {
    /// Number of frames (actions) to record.
    pub frames: usize,
    /// Forward step, metres (Habitat: 0.25).
    pub step_m: f64,
    /// Turn step, degrees (Habitat: 10).
    pub turn_deg: f64,
    /// Camera height above the floor, metres (Habitat / RNR-Map: 1.25).
    pub camera_height_m: f64,
}

impl Default for WalkConfig {
    fn default() -> Self {
        Self {
            frames: 300,
            step_m: 0.25,
            turn_deg: 10.0,
            camera_height_m: 1.25,
        }
    }
}

/// One recorded agent state.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct AgentState {
    pub x: f64,
    pub z: f64,
    /// lernr's yaw: the camera looks along (-sin yaw, 0, -cos yaw).
    pub yaw_rad: f64,
}

impl AgentState {
    /// The camera pose (x right, y up, looking along -z).
    pub fn camera_to_world(&self, camera_height_m: f64) -> Pose {
        yaw_pose(self.x, camera_height_m, self.z, self.yaw_rad)
    }
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI
}

/// Plans an exploration walk of `cfg.frames` states on `grid`, starting in the hallway. Deterministic in
/// `seed`. Returns fewer states only if the grid has no free cell.
pub(crate) fn exploration_walk(
    layout: &Layout,
    grid: &WalkableGrid,
    seed: u64,
    cfg: &WalkConfig,
) -> Vec<AgentState> {
    let mut rng = SimRng::new(seed, 2);
    let mut states = Vec::with_capacity(cfg.frames);
    let hall = layout
        .rooms
        .iter()
        .find(|r| r.kind == RoomKind::Hallway)
        .unwrap_or(&layout.rooms[0]);
    let c = hall.rect.center();
    let Some(start) = grid.nearest_free(c[0], c[1]) else {
        return states;
    };
    let reachable = grid.reachable_from(start);
    let turn = cfg.turn_deg.to_radians();
    let p = grid.center_of(start.0, start.1);
    let mut agent = AgentState {
        x: p[0],
        z: p[1],
        yaw_rad: wrap(rng.index((360.0 / cfg.turn_deg).round().max(1.0) as usize) as f64 * turn),
    };
    states.push(agent);
    let full_turn = (std::f64::consts::TAU / turn).round() as usize;
    look_around(&mut agent, &mut states, full_turn, turn, cfg.frames);

    // Goals: rooms in a shuffled cycle, a random reachable cell in each.
    let mut room_order: Vec<usize> = (0..layout.rooms.len()).collect();
    let mut cycle = 0usize;
    let mut failures = 0;
    while states.len() < cfg.frames && failures < 50 {
        if cycle.is_multiple_of(room_order.len()) {
            rng.shuffle(&mut room_order);
        }
        let room = &layout.rooms[room_order[cycle % room_order.len()]];
        cycle += 1;
        let cells = goal_cells(grid, &reachable, &room.rect);
        if cells.is_empty() {
            failures += 1;
            continue;
        }
        let goal = *rng.pick(&cells);
        let Some(here) = grid.cell_of(agent.x, agent.z) else {
            break;
        };
        let here = if grid.is_free(here.0, here.1) {
            here
        } else {
            start
        };
        let Some(path) = grid.shortest_path(here, goal) else {
            failures += 1;
            continue;
        };
        let waypoints = path_waypoints(grid, &path, cfg.step_m);
        follow_waypoints(&mut agent, &mut states, &waypoints, turn, cfg.frames);
        if rng.chance(0.5) {
            look_around(&mut agent, &mut states, full_turn, turn, cfg.frames);
        }
    }
    states.truncate(cfg.frames);
    states
}

/// Turns on the spot by `turn` a full circle (`full_turn` steps) less one, recording each state, until `frames`
/// states are recorded.
fn look_around(
    agent: &mut AgentState,
    states: &mut Vec<AgentState>,
    full_turn: usize,
    turn: f64,
    frames: usize,
) {
    for _ in 1..full_turn {
        if states.len() >= frames {
            return;
        }
        agent.yaw_rad = wrap(agent.yaw_rad + turn);
        states.push(*agent);
    }
}

/// Reachable grid cells (row-major order) whose centres lie in `rect` shrunk by 0.3 m.
fn goal_cells(grid: &WalkableGrid, reachable: &[bool], rect: &Rect) -> Vec<(usize, usize)> {
    (0..grid.rows)
        .flat_map(|r| (0..grid.cols).map(move |c| (r, c)))
        .filter(|&(r, c)| {
            let p = grid.center_of(r, c);
            reachable[r * grid.cols + c] && rect.inflate(-0.3).contains(p[0], p[1])
        })
        .collect()
}

/// Waypoints every `step_m` along the polyline through the path's cell centres, ending at its last cell.
fn path_waypoints(grid: &WalkableGrid, path: &[(usize, usize)], step_m: f64) -> Vec<[f64; 2]> {
    let pts: Vec<[f64; 2]> = path.iter().map(|&(r, c)| grid.center_of(r, c)).collect();
    let mut waypoints = Vec::new();
    let mut carried = 0.0;
    for w in pts.windows(2) {
        let seg = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt();
        let mut t = step_m - carried;
        while t <= seg {
            let f = t / seg;
            waypoints.push([
                w[0][0] + f * (w[1][0] - w[0][0]),
                w[0][1] + f * (w[1][1] - w[0][1]),
            ]);
            t += step_m;
        }
        carried = seg - (t - step_m);
    }
    if let Some(last) = pts.last() {
        waypoints.push(*last);
    }
    waypoints
}

/// Walks to each waypoint in turn: turns towards it in `turn` steps, then steps onto it, recording a state
/// after every action, until `frames` states are recorded.
fn follow_waypoints(
    agent: &mut AgentState,
    states: &mut Vec<AgentState>,
    waypoints: &[[f64; 2]],
    turn: f64,
    frames: usize,
) {
    for wp in waypoints {
        let (dx, dz) = (wp[0] - agent.x, wp[1] - agent.z);
        let dist = (dx * dx + dz * dz).sqrt();
        if dist < 1e-6 {
            continue;
        }
        let desired = (-dx).atan2(-dz);
        loop {
            let diff = wrap(desired - agent.yaw_rad);
            if diff.abs() <= turn / 2.0 || states.len() >= frames {
                break;
            }
            agent.yaw_rad = wrap(agent.yaw_rad + turn * diff.signum());
            states.push(*agent);
        }
        if states.len() >= frames {
            break;
        }
        agent.x = wp[0];
        agent.z = wp[1];
        states.push(*agent);
    }
}
