//! Can the household heads' own confidence tell simulated frames from real photographs (and so gate a blend
//! with the ImageNet bridge)? Prints percentiles of the heads' patch confidences
//! (`VisionLanguage::patch_confidences`: the probability of the most likely training label) over simulated
//! frames, and for each photograph the share of its patches below those percentiles (docs/imagenet-bridge.md,
//! "Limits").
//!
//! `cargo run --release --example bridge_confidence -- --sim SIM_DIR… --photos PHOTO…` (frames: each
//! SIM_DIR's `rgb/*.png`, as `lernr sim` writes them).

use lernr::vl::{HouseholdVl, VisionLanguage};

fn confidences(vl: &HouseholdVl, path: &std::path::Path) -> anyhow::Result<Vec<f32>> {
    let s = vl.tower.config.image_size;
    let rgb = lernr::core::image::square_rgb(&image::open(path)?.to_rgb8(), s);
    let dense = vl.dense_frames(&[&rgb], s, s)?.remove(0);
    Ok(vl.patch_confidences(&dense)?)
}

fn main() -> anyhow::Result<()> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let vl = HouseholdVl::load(
        &root.join(lernr::models::household::DEFAULT_HOUSEHOLD_DIR),
        &root.join(lernr::models::minilm::DEFAULT_MINILM_DIR),
    )?;
    let (mut sims, mut photos, mut into_photos) = (Vec::new(), Vec::new(), false);
    for arg in std::env::args().skip(1) {
        match arg.as_str() {
            "--sim" => into_photos = false,
            "--photos" => into_photos = true,
            _ if into_photos => photos.push(std::path::PathBuf::from(arg)),
            _ => sims.push(std::path::PathBuf::from(arg)),
        }
    }
    let mut sim = Vec::new();
    for dir in &sims {
        let mut frames: Vec<_> = std::fs::read_dir(dir.join("rgb"))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        frames.sort();
        for f in frames {
            sim.extend(confidences(&vl, &f)?);
        }
    }
    anyhow::ensure!(!sim.is_empty(), "no simulated frames (--sim SIM_DIR…)");
    sim.sort_by(f32::total_cmp);
    let pct = |q: f32| sim[((sim.len() - 1) as f32 * q) as usize];
    let qs = [0.01, 0.05, 0.10, 0.25, 0.5];
    println!(
        "{} simulated patches: confidence at {}",
        sim.len(),
        qs.iter()
            .map(|q| format!("p{:.0} {:.3}", q * 100.0, pct(*q)))
            .collect::<Vec<_>>()
            .join(", ")
    );
    for p in &photos {
        let mut c = confidences(&vl, p)?;
        let shares: Vec<String> = qs[..3]
            .iter()
            .map(|q| {
                let t = pct(*q);
                format!(
                    "{:.2}",
                    c.iter().filter(|v| **v < t).count() as f32 / c.len() as f32
                )
            })
            .collect();
        c.sort_by(f32::total_cmp);
        println!(
            "{}: median confidence {:.2}; share of patches below p1 / p5 / p10: {}",
            p.display(),
            c[c.len() / 2],
            shares.join(" / ")
        );
    }
    Ok(())
}
