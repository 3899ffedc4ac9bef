//! Criterion benchmarks of image localization (`lernr locate`) on a 128 × 128 map, 36 headings:
//! * `locate_training_free`: one query's full search (Gram matrix, 36 headings over the observed area,
//!   refinement of the candidates);
//! * `locate_learned`: the same with the learned encoders (the query's encoder and the search), when
//!   `models/locator/` holds weights;
//! * `prepare_map_learned`: what a map costs once (normalisation and the key encoder).
//!
//! The map is synthetic (random unit latents and geometry on a disc of ≈ 3,800 observed cells, an apartment's
//! worth) and the query a 90° view cone of 4 m (≈ 200 cells): the search's cost depends on these sizes, not on the content.
//! The query's encoding by the RNR encoder is `benches/rnr.rs`'s `encode_splat_128`.
//! Run: `RAYON_NUM_THREADS=2 cargo bench --bench locate`.

use criterion::{criterion_group, criterion_main, Criterion};
use lernr::core::rng::SimRng;
use lernr::map::{HeightConfig, LatentMap};
use lernr::models::locator::LocatorNet;
use lernr::query::locate::{LocateConfig, Locator, QueryPatch};
use lernr::{GridSpec, Pose};

fn synthetic_map() -> LatentMap {
    let grid = GridSpec::default();
    let dim = 32;
    let mut map = LatentMap::new(grid, dim, Pose::identity(), HeightConfig::default()).unwrap();
    let s = grid.size_cells;
    let cells = s * s;
    let mut rng = SimRng::new(1, 1);
    for cell in 0..cells {
        let (r, c) = ((cell / s) as f64 - 64.0, (cell % s) as f64 - 64.0);
        if r.hypot(c) > 35.0 {
            continue;
        }
        let v: Vec<f32> = (0..dim).map(|_| rng.unit() as f32 - 0.3).collect();
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        for (ch, x) in v.iter().enumerate() {
            map.rnr[ch * cells + cell] = x / n;
        }
        map.rnr_count[cell] = 10;
        map.heights.point_count[cell] = 40;
        map.heights.floor_count[cell] = rng.index(40) as u32;
        map.heights.obstacle_count[cell] =
            rng.index(40 - map.heights.floor_count[cell] as usize) as u32;
    }
    map
}

fn view_cone(dim: usize) -> QueryPatch {
    let mut rng = SimRng::new(2, 1);
    let mut q = QueryPatch {
        dim,
        offsets_cells: Vec::new(),
        latents: Vec::new(),
        counts: Vec::new(),
        geometry: Vec::new(),
    };
    for x in -16i32..=16 {
        for z in -16i32..=0 {
            if ((x * x + z * z) as f64).sqrt() <= 16.0 && x.abs() <= -z {
                q.offsets_cells.push([x, z]);
                q.latents.extend((0..dim).map(|_| rng.unit() as f32 - 0.3));
                q.counts.push(5);
                let f = rng.unit() as f32;
                q.geometry.extend([f, 1.0 - f, 0.0]);
            }
        }
    }
    q
}

fn bench(c: &mut Criterion) {
    let map = synthetic_map();
    let query = view_cone(map.latent_dim);
    let cfg = LocateConfig::default();
    let free = Locator::new(&map, cfg).unwrap();
    c.bench_function("locate_training_free", |b| {
        b.iter(|| free.locate(&query).unwrap())
    });
    if let Some(net) = LocatorNet::load_default().unwrap() {
        let learned = Locator::learned(&map, cfg, &net).unwrap();
        c.bench_function("locate_learned", |b| {
            b.iter(|| learned.locate(&query).unwrap())
        });
        c.bench_function("prepare_map_learned", |b| {
            b.iter(|| Locator::learned(&map, cfg, &net).unwrap())
        });
    } else {
        eprintln!("no learned localizer in models/locator/: locate_learned skipped");
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
