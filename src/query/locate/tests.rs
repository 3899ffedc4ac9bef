use super::correlate::{heading_yaw, rotate_offset};
use super::*;
use crate::core::geometry::GridSpec;
use crate::core::rng::SimRng;
use crate::map::HeightConfig;

/// A map of `size` cells with random unit latents of `dim` channels on a blob of observed cells.
fn random_map(size: usize, dim: usize, seed: u64) -> LatentMap {
    let grid = GridSpec::new(size, 0.25).unwrap();
    let mut map = LatentMap::new(grid, dim, Pose::identity(), HeightConfig::default()).unwrap();
    let mut rng = SimRng::new(seed, 1);
    let cells = size * size;
    let centre = size as f64 / 2.0;
    for cell in 0..cells {
        let (r, c) = ((cell / size) as f64, (cell % size) as f64);
        // An irregular observed area: a disc with a bite out of it.
        let inside =
            (r - centre).hypot(c - centre) < centre * 0.8 && !(r > centre && c > centre + 2.0);
        if !inside {
            continue;
        }
        let v: Vec<f32> = (0..dim).map(|_| rng.unit() as f32 - 0.3).collect();
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        for (ch, x) in v.iter().enumerate() {
            map.rnr[ch * cells + cell] = x / norm;
        }
        map.rnr_count[cell] = 1 + rng.index(20) as u32;
        let points = 1 + rng.index(50) as u32;
        let floor = rng.index(points as usize + 1) as u32;
        map.heights.point_count[cell] = points;
        map.heights.floor_count[cell] = floor;
        map.heights.obstacle_count[cell] = rng.index((points - floor) as usize + 1) as u32;
    }
    map
}

/// The features of map cell `m` as the module docs define them, in f64: latents, then geometry shares.
fn raw(map: &LatentMap, m: usize) -> Vec<f64> {
    let cells = map.grid.num_cells();
    let mut v: Vec<f64> = (0..map.latent_dim)
        .map(|ch| map.rnr[ch * cells + m] as f64)
        .collect();
    let h = &map.heights;
    let n = h.point_count[m] as f64;
    if n > 0.0 {
        let (f, o) = (h.floor_count[m] as f64 / n, h.obstacle_count[m] as f64 / n);
        v.extend([f, o, 1.0 - f - o]);
    } else {
        v.extend([0.0; 3]);
    }
    v
}

fn latent(map: &LatentMap, cell: usize) -> Vec<f32> {
    let cells = map.grid.num_cells();
    (0..map.latent_dim)
        .map(|ch| map.rnr[ch * cells + cell])
        .collect()
}

/// The formula of the module docs, computed directly from the map for one pose, in f64.
fn brute_force(map: &LatentMap, query: &QueryPatch, r: i64, c: i64, yaw: f64) -> (f64, f64) {
    let s = map.grid.size_cells as i64;
    let cells = map.grid.num_cells();
    let dim = map.latent_dim + GEOMETRY_CHANNELS;
    let observed: Vec<usize> = (0..cells).filter(|&k| map.rnr_count[k] > 0).collect();
    let rows: Vec<Vec<f64>> = observed.iter().map(|&k| raw(map, k)).collect();
    let n = rows.len() as f64;
    let mean: Vec<f64> = (0..dim)
        .map(|ch| rows.iter().map(|v| v[ch]).sum::<f64>() / n)
        .collect();
    let scale: Vec<f64> = (0..dim)
        .map(|ch| {
            let std = (rows.iter().map(|v| (v[ch] - mean[ch]).powi(2)).sum::<f64>() / n).sqrt();
            let w = if ch >= map.latent_dim {
                GEOMETRY_WEIGHT as f64
            } else {
                1.0
            };
            if std > 1e-6 {
                w / std
            } else {
                0.0
            }
        })
        .collect();
    let norm =
        |v: &[f64]| -> Vec<f64> { (0..dim).map(|ch| (v[ch] - mean[ch]) * scale[ch]).collect() };
    let mut qnorm2 = 0.0;
    let (mut num, mut energy, mut hits) = (0.0, 0.0, 0.0);
    for (j, &g) in query.offsets_cells.iter().enumerate() {
        let mut qraw: Vec<f64> = (0..query.dim)
            .map(|ch| query.latents[j * query.dim + ch] as f64)
            .collect();
        qraw.extend(
            (0..GEOMETRY_CHANNELS).map(|k| query.geometry[j * GEOMETRY_CHANNELS + k] as f64),
        );
        let q = norm(&qraw);
        qnorm2 += q.iter().map(|v| v * v).sum::<f64>();
        let [dr, dc] = rotate_offset(g, yaw);
        let (rr, cc) = (r + dr as i64, c + dc as i64);
        if rr < 0 || cc < 0 || rr >= s || cc >= s {
            continue;
        }
        let m = (rr * s + cc) as usize;
        if map.rnr_count[m] == 0 {
            continue;
        }
        let w = norm(&raw(map, m));
        num += q.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>();
        energy += w.iter().map(|v| v * v).sum::<f64>();
        hits += 1.0;
    }
    let score = if energy > 0.0 {
        num / (qnorm2.sqrt() * energy.sqrt())
    } else {
        0.0
    };
    (score, hits / query.len() as f64)
}

fn random_query(dim: usize, n: usize, seed: u64) -> QueryPatch {
    let mut rng = SimRng::new(seed, 2);
    let mut patch = QueryPatch {
        dim,
        offsets_cells: Vec::new(),
        latents: Vec::new(),
        counts: Vec::new(),
        geometry: Vec::new(),
    };
    for _ in 0..n {
        patch
            .offsets_cells
            .push([rng.index(9) as i32 - 4, -(rng.index(6) as i32)]);
        patch
            .latents
            .extend((0..dim).map(|_| rng.unit() as f32 - 0.5));
        patch.counts.push(1);
        let f = rng.unit() as f32;
        patch.geometry.extend([f, (1.0 - f) * 0.5, (1.0 - f) * 0.5]);
    }
    patch
}

#[test]
fn the_correlation_matches_a_brute_force_reference_at_every_cell_and_heading() {
    let map = random_map(24, 6, 3);
    let query = random_query(6, 17, 4);
    let (observed, raw_map) = features::raw_cell_features(&map);
    let dim = map.latent_dim + GEOMETRY_CHANNELS;
    let normalizer = features::Normalizer::fit(&raw_map, dim);
    let index = correlate::MapIndex::new(
        map.grid.size_cells,
        dim,
        observed,
        normalizer.apply(&raw_map),
    );
    let prepared = index.prepare_query(
        &query.offsets_cells,
        &normalizer.apply(&query.raw_features()),
    );
    let headings = 36;
    let volume = index.coarse(&prepared, headings);
    let [r0, r1, c0, c1] = volume.area;
    let (cols, per) = (c1 - c0 + 1, (r1 - r0 + 1) * (c1 - c0 + 1));
    let mut worst = 0f64;
    for h in 0..headings {
        let yaw = heading_yaw(h, headings);
        for r in r0..=r1 {
            for c in c0..=c1 {
                let (want, want_overlap) = brute_force(&map, &query, r as i64, c as i64, yaw);
                let got = volume.score[h * per + (r - r0) * cols + (c - c0)] as f64;
                worst = worst.max((got - want).abs());
                let (at, overlap) = index.score_at(&prepared, r as i64, c as i64, yaw);
                assert!((at as f64 - want).abs() < 1e-5, "score_at h {h} ({r}, {c})");
                assert!((overlap as f64 - want_overlap).abs() < 1e-6);
            }
        }
    }
    assert!(worst < 1e-5, "largest difference {worst}");
}

#[test]
fn a_patch_cut_out_of_the_map_and_turned_is_found_at_its_cell_and_heading() {
    let map = random_map(48, 8, 11);
    let s = map.grid.size_cells;
    let locator = Locator::new(&map, LocateConfig::default()).unwrap();
    // A view-shaped patch: cells up to 4 m ahead within ±45°.
    let offsets: Vec<[i32; 2]> = (-16i32..=16)
        .flat_map(|x| (-16..=0).map(move |z| [x, z]))
        .filter(|&[x, z]| ((x * x + z * z) as f64).sqrt() <= 16.0 && x.abs() <= -z)
        .collect();
    let mut found = 0;
    for (k, &(r, c, h)) in [
        (24usize, 20usize, 0usize),
        (20, 24, 7),
        (26, 18, 13),
        (22, 22, 27),
        (24, 16, 35),
    ]
    .iter()
    .enumerate()
    {
        let yaw = heading_yaw(h, DEFAULT_HEADINGS);
        let mut patch = QueryPatch {
            dim: map.latent_dim,
            offsets_cells: Vec::new(),
            latents: Vec::new(),
            counts: Vec::new(),
            geometry: Vec::new(),
        };
        for &g in &offsets {
            let [dr, dc] = rotate_offset(g, yaw);
            let (rr, cc) = (r as i32 + dr, c as i32 + dc);
            let m = rr as usize * s + cc as usize;
            if map.rnr_count[m] == 0 {
                continue;
            }
            patch.offsets_cells.push(g);
            patch.latents.extend(latent(&map, m));
            patch.counts.push(map.rnr_count[m]);
            patch
                .geometry
                .extend(features::geometry_of(&map.heights, m));
        }
        let location = locator.locate(&patch).unwrap();
        let best = location.best().unwrap();
        assert_eq!(best.cell, (r, c), "case {k}");
        assert!(
            angle_difference(best.yaw_rad, yaw) < 1e-9,
            "case {k}: heading {} for {}",
            best.heading_deg,
            yaw.to_degrees()
        );
        assert!(
            (best.score - 1.0).abs() < 1e-5,
            "case {k}: score {}",
            best.score
        );
        assert!(location.low_confidence.is_none(), "case {k}");
        found += 1;
    }
    assert_eq!(found, 5);
}

#[test]
fn candidates_are_distinct_and_sorted() {
    let map = random_map(40, 8, 5);
    let query = random_query(8, 30, 6);
    let cfg = LocateConfig {
        candidates: 4,
        ..LocateConfig::default()
    };
    let location = Locator::new(&map, cfg).unwrap().locate(&query).unwrap();
    assert_eq!(location.candidates.len(), 4);
    for pair in location.candidates.windows(2) {
        assert!(pair[0].score >= pair[1].score);
    }
    for (i, a) in location.candidates.iter().enumerate() {
        for b in &location.candidates[i + 1..] {
            let d = (a.position_m.0 - b.position_m.0).hypot(a.position_m.1 - b.position_m.1);
            // Refinement may move a candidate by one cell (0.25 m · √2) towards another.
            assert!(
                d >= DEFAULT_MIN_SEPARATION_M - 2.0 * 0.25 * 2f64.sqrt() - 1e-9,
                "{d}"
            );
        }
    }
    // Random latents match nowhere: the answer says so.
    assert!(location.low_confidence.is_some());
}

#[test]
fn bad_queries_and_maps_are_refused() {
    let map = random_map(24, 6, 3);
    let locator = Locator::new(&map, LocateConfig::default()).unwrap();
    let empty = QueryPatch {
        dim: 6,
        offsets_cells: vec![],
        latents: vec![],
        counts: vec![],
        geometry: vec![],
    };
    let err = locator.locate(&empty).unwrap_err().to_string();
    assert!(err.contains("no depth reading"), "{err}");
    let other_dim = random_query(5, 3, 1);
    assert!(matches!(
        locator.locate(&other_dim),
        Err(Error::ModelMismatch(_))
    ));
    let blank = LatentMap::new(
        GridSpec::new(16, 0.25).unwrap(),
        6,
        Pose::identity(),
        HeightConfig::default(),
    )
    .unwrap();
    let err = Locator::new(&blank, LocateConfig::default())
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("no RNR latents"), "{err}");
    let bad = LocateConfig {
        headings: 0,
        ..LocateConfig::default()
    };
    assert!(matches!(Locator::new(&map, bad), Err(Error::Config(_))));
}

#[test]
fn a_query_off_the_map_is_answered_with_low_confidence() {
    let map = random_map(24, 6, 3);
    let locator = Locator::new(&map, LocateConfig::default()).unwrap();
    // Cells far ahead of the camera only: wherever it stands in the observed area, most land off the map.
    let mut query = random_query(6, 10, 9);
    for g in &mut query.offsets_cells {
        g[1] -= 40;
    }
    let location = locator.locate(&query).unwrap();
    let why = location.low_confidence.expect("low confidence");
    assert!(why.contains("land on observed map cells"), "{why}");
}

#[test]
fn angles_wrap() {
    assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
    assert!((wrap_angle(-std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
    assert!((angle_difference(0.1, -0.1) - 0.2).abs() < 1e-12);
    assert!((angle_difference(3.1, -3.1) - (std::f64::consts::TAU - 6.2)).abs() < 1e-12);
}
