//! CLIP and query benchmarks (release, run with `RAYON_NUM_THREADS=2 cargo bench --bench clip`):
//! * `clip_b32_image_batch8`: ViT-B/32-sized image tower (random weights), a batch of 8 images (report ÷ 8);
//! * `clip_b32_text_short`: ViT-B/32-sized text tower, one short prompt ("a couch"), tokenized;
//! * `score_128x128x512_4neg`: scoring a 128 × 128 map of 512-d codes against a query and 4 negatives.

use criterion::{criterion_group, criterion_main, Criterion};
use lernr::core::geometry::pose::Pose;
use lernr::core::geometry::GridSpec;
use lernr::map::{HeightConfig, LatentMap, VlChannels, VlMode};
use lernr::models::clip::{ClipConfig, ClipModel};
use lernr::query::{score_cells, ScoreMode};
use lernr::vl::{PatchWeighting, VlIdentity};

fn benches(c: &mut Criterion) {
    let cfg = ClipConfig::vit_b32();
    let varmap = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(
        &varmap,
        candle_core::DType::F32,
        &candle_core::Device::Cpu,
    );
    let model = ClipModel::new(vb, &cfg).expect("random ViT-B/32");
    let pixels =
        candle_core::Tensor::randn(0f32, 1.0, (8, 3, 224, 224), &candle_core::Device::Cpu).unwrap();
    let mut g = c.benchmark_group("clip");
    g.sample_size(10);
    g.bench_function("clip_b32_image_batch8", |b| {
        b.iter(|| model.embed_pixels(&pixels).unwrap())
    });
    let shared = std::env::var_os("LERNR_SHARED")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    let tok = lernr::models::clip::preprocess::ClipTokenizer::from_file(
        &shared.join("models/clip/tokenizer.json"),
        77,
    )
    .expect("tokenizer");
    g.bench_function("clip_b32_text_short", |b| {
        b.iter(|| {
            let ids = tok.encode("a couch").unwrap();
            model.embed_token_ids(&[ids]).unwrap()
        })
    });
    g.finish();

    let s = 128;
    let d = 512;
    let mut map = LatentMap::new(
        GridSpec::default(),
        32,
        Pose::identity(),
        HeightConfig::default(),
    )
    .unwrap();
    let data: Vec<f32> = (0..d * s * s)
        .map(|i| ((i * 2654435761usize) % 1000) as f32 / 1000.0 - 0.5)
        .collect();
    map.vl = Some(VlChannels {
        weight_sum: Vec::new(),
        mode: VlMode::Global,
        weighting: PatchWeighting::Uniform,
        identity: VlIdentity {
            backend: "bench".into(),
            weights: "none".into(),
            sha256: "0".into(),
            dim: d,
            config_sha256: None,
            bridge: None,
        },
        data,
        count: vec![1; s * s],
    });
    let unit = |seed: usize| -> Vec<f32> {
        let v: Vec<f32> = (0..d)
            .map(|i| (((i + 7) * (seed + 3) * 40503) % 997) as f32 - 498.0)
            .collect();
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter().map(|x| x / n).collect()
    };
    let q = unit(0);
    let negs: Vec<Vec<f32>> = (1..5).map(unit).collect();
    let vl = map.vl.as_ref().unwrap();
    c.bench_function("score_128x128x512_4neg", |b| {
        b.iter(|| score_cells(vl, &q, &negs, ScoreMode::Joint, lernr::query::JOINT_SCALE).unwrap())
    });
}

criterion_group!(clip, benches);
criterion_main!(clip);
