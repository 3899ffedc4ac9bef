//! Times one training step (forward, loss, backward, AdamW update) of the household VL image tower with
//! candle's autograd — the measurement the burn-vs-candle training decision of issue 5 needs.
//!
//! `cargo run --release --example household_train_step -- [BATCH] [CONFIG_JSON]` (default: the shipped
//! architecture)

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use lernr::models::household::{HouseholdImageTower, HouseholdVlConfig};

fn main() -> anyhow::Result<()> {
    let batch: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(16);
    let dev = Device::Cpu;
    let cfg = match std::env::args().nth(2) {
        Some(path) => HouseholdVlConfig::from_json_file(std::path::Path::new(&path))?,
        None => HouseholdVlConfig::default(),
    };
    let vm = VarMap::new();
    let tower = HouseholdImageTower::new(VarBuilder::from_varmap(&vm, DType::F32, &dev), &cfg)?;
    let mut opt = AdamW::new(
        vm.all_vars(),
        ParamsAdamW {
            lr: 1e-3,
            ..Default::default()
        },
    )?;
    // Synthetic batch: pixels, 23 label embeddings, a label per patch.
    let x = Tensor::randn(0f32, 1.0, (batch, 3, 128, 128), &dev)?;
    let labels = Tensor::randn(0f32, 1.0, (23, cfg.embed_dim), &dev)?;
    let labels = labels.broadcast_div(&labels.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?)?;
    let g = cfg.grid();
    let target = Tensor::from_vec(
        (0..batch * g * g)
            .map(|i| (i % 23) as u32)
            .collect::<Vec<_>>(),
        batch * g * g,
        &dev,
    )?;
    let mut times = Vec::new();
    for step in 0..6 {
        let t0 = std::time::Instant::now();
        let (patches, _) = tower.forward_t(&x, true)?;
        let p = patches
            .permute((0, 2, 3, 1))?
            .reshape((batch * g * g, cfg.embed_dim))?;
        let p = p.broadcast_div(&p.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?.maximum(1e-6)?)?;
        let logits = (p.matmul(&labels.t()?)? * 20.0)?;
        let loss = candle_nn::loss::cross_entropy(&logits, &target)?;
        opt.backward_step(&loss)?;
        if step > 0 {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "candle autograd, batch {batch}: median step {:.0} ms ({:.1} ms per image)",
        times[times.len() / 2] * 1e3,
        times[times.len() / 2] * 1e3 / batch as f64
    );
    Ok(())
}
