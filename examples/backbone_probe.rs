//! Probe (measurement tool behind the model card's linear-probe figures; `cargo run --release --features train
//! --example backbone_probe [-- dense]`): how well do frozen ImageNet features (EfficientNet-Lite0) of object crops tell the household classes
//! apart, through a linear map into MiniLM's space trained on train-split crops? Zero-shot top-1 on eval crops.
use candle_core::{DType, Device, Tensor, D};
use candle_nn::{Optimizer, VarBuilder, VarMap};
use lernr::models::efficientnet_lite::EfficientNetLite;
use lernr::models::household::HouseholdVlConfig;
use lernr::sim::classes::Split;
use lernr::tasks::train::eval_data;
use lernr::tasks::train::household::*;
use rayon::prelude::*;

fn feats(net: &EfficientNetLite, rgb: &[f32]) -> Vec<f32> {
    let size: usize = std::env::var("PROBE_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(128);
    let big;
    let rgb = if size != 128 {
        big = lernr::core::image::resize_bilinear(rgb, 3, 128, 128, size, size);
        &big[..]
    } else {
        rgb
    };
    let f = net.features(rgb, size, size, &[10], true, 1);
    let logits = net.classify_features(&f).unwrap();
    let (h, hh, hw) = f.head.unwrap();
    let mut out: Vec<f32> = h
        .chunks(hh * hw)
        .map(|p| p.iter().sum::<f32>() / (hh * hw) as f32)
        .collect();
    let (t, _, th, tw) = &f.taps[0];
    out.extend(
        t.chunks(th * tw)
            .map(|p| p.iter().sum::<f32>() / (th * tw) as f32),
    );
    out.extend(logits);
    out
}

/// Per-patch features of a frame: tap 10 (112) + head (1280) upsampled ×2 (nearest): [64][1392].
fn patch_feats(net: &EfficientNetLite, rgb: &[f32]) -> Vec<Vec<f32>> {
    let f = net.features(rgb, 128, 128, &[10], true, 1);
    let (h, hh, hw) = f.head.unwrap();
    let (t, tc, th, tw) = &f.taps[0];
    (0..th * tw)
        .map(|p| {
            let (y, x) = (p / tw, p % tw);
            let mut v: Vec<f32> = (0..*tc).map(|c| t[c * th * tw + p]).collect();
            let q = (y / 2) * hw + x / 2;
            v.extend((0..1280).map(|c| h[c * hh * hw + q]));
            v
        })
        .collect()
}

fn dense_probe(
    net: &EfficientNetLite,
    library: &lernr::sim::catalog::AssetLibrary,
    labels: &Tensor,
) -> anyhow::Result<()> {
    let dev = Device::Cpu;
    let model = HouseholdVlConfig::default();
    let (train_frames, _) =
        collect_samples(library, &eval_data(Split::Train, 1000, 20, 300, 4), &model)?;
    let (eval_frames, _) =
        collect_samples(library, &eval_data(Split::Eval, 5000, 8, 300, 0), &model)?;
    let t1 = std::time::Instant::now();
    let rows = |frames: &[Sample], keep_surface: u32| -> Vec<(Vec<f32>, u32)> {
        frames
            .par_iter()
            .enumerate()
            .flat_map(|(i, s)| {
                let pf = patch_feats(net, &s.rgb);
                pf.into_iter()
                    .zip(&s.patch_labels)
                    .enumerate()
                    .filter_map(|(k, (f, l))| {
                        let l = (*l)? as u32;
                        // Keep every object patch, a fraction of surface patches.
                        if l >= 20 && !((i * 64 + k) as u32).is_multiple_of(keep_surface) {
                            return None;
                        }
                        Some((f, l))
                    })
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    let train = rows(&train_frames, 8);
    let eval = rows(&eval_frames, 1);
    println!(
        "dense features {:.1}s: {} train rows, {} eval rows",
        t1.elapsed().as_secs_f64(),
        train.len(),
        eval.len()
    );
    let d = train[0].0.len();
    let standardiser = Standardiser::fit(&train);
    let to_t = |rows: &[(Vec<f32>, u32)]| standardiser.tensors(rows, &dev);
    let (xt, yt) = to_t(&train)?;
    let (xe, ye) = to_t(&eval)?;
    let mut counts = [1f32; 23];
    for r in &train {
        counts[r.1 as usize] += 1.0;
    }
    let mc = counts.iter().sum::<f32>() / 23.0;
    let w = Tensor::from_vec(
        counts
            .iter()
            .map(|c| (mc / c).sqrt().clamp(0.1, 10.0))
            .collect::<Vec<f32>>(),
        23,
        &dev,
    )?;
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
    let l1 = candle_nn::linear(d, 384, vb.pp("l1"))?;
    let fwd = |x: &Tensor| -> candle_core::Result<Tensor> {
        let h = candle_nn::Module::forward(&l1, x)?;
        let h = h.broadcast_div(&h.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?)?;
        h.matmul(&labels.t()?)? * 20.0
    };
    let mut opt = candle_nn::AdamW::new(
        vm.all_vars(),
        candle_nn::ParamsAdamW {
            lr: 1e-3,
            weight_decay: 0.1,
            ..Default::default()
        },
    )?;
    let mut rng = lernr::core::rng::SimRng::new(0, 1);
    let n = train.len();
    for epoch in 0..12 {
        for ids in shuffled_batches(n, 512, &mut rng, &dev)? {
            let y = yt.index_select(&ids, 0)?;
            let logp = candle_nn::ops::log_softmax(&fwd(&xt.index_select(&ids, 0)?)?, D::Minus1)?;
            let nll = logp.gather(&y.unsqueeze(1)?, 1)?.squeeze(1)?.neg()?;
            let wy = w.index_select(&y, 0)?;
            let loss = ((nll * &wy)?.sum_all()? / wy.sum_all()?)?;
            opt.backward_step(&loss)?;
        }
        if epoch % 3 == 2 {
            let p: Vec<u32> = fwd(&xe)?.argmax(D::Minus1)?.to_vec1()?;
            let y: Vec<u32> = ye.to_vec1()?;
            let (mut oc, mut ot, mut ac) = (0, 0, 0);
            for (a, b) in p.iter().zip(&y) {
                ac += (a == b) as usize;
                if *b < 20 {
                    ot += 1;
                    oc += (a == b) as usize;
                }
            }
            println!(
                "dense epoch {epoch}: patch {:.3} object patches {:.3}",
                ac as f64 / y.len() as f64,
                oc as f64 / ot as f64
            );
        }
    }
    Ok(())
}

/// Row indices `0..n` in a fresh random order, as index tensors of `batch` rows.
fn shuffled_batches(
    n: usize,
    batch: usize,
    rng: &mut lernr::core::rng::SimRng,
    dev: &Device,
) -> anyhow::Result<Vec<Tensor>> {
    let mut idx: Vec<u32> = (0..n as u32).collect();
    rng.shuffle(&mut idx);
    idx.chunks(batch)
        .map(|c| Ok(Tensor::from_vec(c.to_vec(), c.len(), dev)?))
        .collect()
}

/// Per-feature standardisation fitted on training rows.
struct Standardiser {
    mean: Vec<f32>,
    std: Vec<f32>,
}

impl Standardiser {
    fn fit(rows: &[(Vec<f32>, u32)]) -> Self {
        let (d, n) = (rows[0].0.len(), rows.len() as f32);
        let mut mean = vec![0f32; d];
        for (f, _) in rows {
            mean.iter_mut().zip(f).for_each(|(m, v)| *m += v / n);
        }
        let mut var = vec![0f32; d];
        for (f, _) in rows {
            for ((s, v), m) in var.iter_mut().zip(f).zip(&mean) {
                *s += (v - m).powi(2) / n;
            }
        }
        let std = var.iter().map(|v| v.sqrt().max(1e-4)).collect();
        Self { mean, std }
    }

    /// `(standardised features [n, d], targets [n])`.
    fn tensors(&self, rows: &[(Vec<f32>, u32)], dev: &Device) -> anyhow::Result<(Tensor, Tensor)> {
        let x: Vec<f32> = rows
            .iter()
            .flat_map(|(f, _)| {
                f.iter()
                    .zip(&self.mean)
                    .zip(&self.std)
                    .map(|((v, m), s)| (v - m) / s)
            })
            .collect();
        let y: Vec<u32> = rows.iter().map(|r| r.1).collect();
        Ok((
            Tensor::from_vec(x, (rows.len(), self.mean.len()), dev)?,
            Tensor::from_vec(y, rows.len(), dev)?,
        ))
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("dense") {
        let library =
            lernr::sim::catalog::AssetLibrary::open(lernr::sim::catalog::default_assets_dir())?;
        let text =
            lernr::models::minilm::MiniLmTextTower::load(std::path::Path::new("models/minilm"))?;
        let net = EfficientNetLite::load(std::path::Path::new("models/efficientnet-lite0"))?;
        let labels = label_embeddings(&text, &Device::Cpu)?;
        return dense_probe(&net, &library, &labels);
    }
    let hidden: usize = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(0);
    let library =
        lernr::sim::catalog::AssetLibrary::open(lernr::sim::catalog::default_assets_dir())?;
    let text = lernr::models::minilm::MiniLmTextTower::load(std::path::Path::new("models/minilm"))?;
    let net = EfficientNetLite::load(std::path::Path::new("models/efficientnet-lite0"))?;
    let model = HouseholdVlConfig::default();
    let dev = Device::Cpu;
    let labels = label_embeddings(&text, &dev)?;
    let classes = labels.narrow(0, 0, 20)?;
    let t0 = std::time::Instant::now();
    let (_, train_crops) =
        collect_samples(&library, &eval_data(Split::Train, 1000, 20, 300, 4), &model)?;
    let (_, eval_crops) =
        collect_samples(&library, &eval_data(Split::Eval, 5000, 8, 300, 0), &model)?;
    let (_, broad_crops) =
        collect_samples(&library, &eval_data(Split::Eval, 5000, 16, 300, 2), &model)?;
    println!(
        "data {:.1}s: {} train, {} eval, {} broad crops",
        t0.elapsed().as_secs_f64(),
        train_crops.len(),
        eval_crops.len(),
        broad_crops.len()
    );
    let t1 = std::time::Instant::now();
    let flip = |rgb: &[f32]| -> Vec<f32> {
        let mut r = rgb.to_vec();
        for row in r.chunks_mut(128) {
            row.reverse();
        }
        r
    };
    let blur = |rgb: &[f32]| -> Vec<f32> {
        let s = lernr::core::image::resize_bilinear(rgb, 3, 128, 128, 64, 64);
        lernr::core::image::resize_bilinear(&s, 3, 64, 64, 128, 128)
    };
    let train: Vec<(Vec<f32>, u32)> = train_crops
        .par_iter()
        .flat_map(|s| {
            let c = s.class.unwrap() as u32;
            vec![
                (feats(&net, &s.rgb), c),
                (feats(&net, &blur(&flip(&s.rgb))), c),
            ]
        })
        .collect();
    let ev = |crops: &[Sample]| -> Vec<(Vec<f32>, u32)> {
        crops
            .par_iter()
            .map(|s| (feats(&net, &s.rgb), s.class.unwrap() as u32))
            .collect()
    };
    let (eval, broad) = (ev(&eval_crops), ev(&broad_crops));
    println!(
        "features {:.1}s ({} train rows)",
        t1.elapsed().as_secs_f64(),
        train.len()
    );
    let (all_train, all_eval, all_broad) = (train, eval, broad);
    for which in ["headtap", "logits", "all"] {
        let cols: Vec<usize> = match which {
            "head" => (0..1280).collect(),
            "headtap" => (0..1392).collect(),
            "logits" => (1392..2392).collect(),
            _ => (0..2392).collect(),
        };
        println!("features: {which}");
        let pick = |rows: &Vec<(Vec<f32>, u32)>| -> Vec<(Vec<f32>, u32)> {
            rows.iter()
                .map(|(f, c)| (cols.iter().map(|&i| f[i]).collect(), *c))
                .collect()
        };
        let (train, eval, broad) = (pick(&all_train), pick(&all_eval), pick(&all_broad));
        let d = train[0].0.len();
        let standardiser = Standardiser::fit(&train);
        let to_t = |rows: &[(Vec<f32>, u32)]| standardiser.tensors(rows, &dev);
        let (xt, yt) = to_t(&train)?;
        let (xe, ye) = to_t(&eval)?;
        let (xb, yb) = to_t(&broad)?;
        for wd in [0.1f64] {
            let vm = VarMap::new();
            let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
            let l1 = candle_nn::linear(d, if hidden > 0 { hidden } else { 384 }, vb.pp("l1"))?;
            let l2 = if hidden > 0 {
                Some(candle_nn::linear(hidden, 384, vb.pp("l2"))?)
            } else {
                None
            };
            let fwd = |x: &Tensor, train: bool| -> candle_core::Result<Tensor> {
                let x = if train {
                    candle_nn::ops::dropout(x, 0.2)?
                } else {
                    x.clone()
                };
                let mut h = candle_nn::Module::forward(&l1, &x)?;
                if let Some(l2) = &l2 {
                    h = candle_nn::Module::forward(l2, &h.relu()?)?;
                }
                let h = h.broadcast_div(&h.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?)?;
                h.matmul(&classes.t()?)? * 20.0
            };
            let mut opt = candle_nn::AdamW::new(
                vm.all_vars(),
                candle_nn::ParamsAdamW {
                    lr: 1e-3,
                    weight_decay: wd,
                    ..Default::default()
                },
            )?;
            let n = train.len();
            let mut rng = lernr::core::rng::SimRng::new(0, 1);
            for epoch in 0..30 {
                for ids in shuffled_batches(n, 128, &mut rng, &dev)? {
                    let loss = candle_nn::loss::cross_entropy(
                        &fwd(&xt.index_select(&ids, 0)?, true)?,
                        &yt.index_select(&ids, 0)?,
                    )?;
                    opt.backward_step(&loss)?;
                }
                if epoch % 10 == 9 {
                    let acc = |x: &Tensor, y: &Tensor| -> anyhow::Result<f64> {
                        let p = fwd(x, false)?.argmax(D::Minus1)?;
                        Ok(p.eq(y)?
                            .to_dtype(DType::F32)?
                            .mean_all()?
                            .to_scalar::<f32>()? as f64)
                    };
                    println!(
                        "wd {wd} hidden {hidden} epoch {epoch}: train {:.3} eval {:.3} broad {:.3}",
                        acc(&xt, &yt)?,
                        acc(&xe, &ye)?,
                        acc(&xb, &yb)?
                    );
                }
            }
        }
    }
    Ok(())
}
