//! Renders every object of a simulated apartment from 1.6 m in front of it (where its front faces), as a
//! contact sheet: a quick look at furniture orientation, sizes and textures.
//!
//! `cargo run --release --example sim_gallery -- ASSETS SEED eval|train OUT.png`

use lernr::core::geometry::pose::yaw_pose;
use lernr::sim::catalog::AssetLibrary;
use lernr::sim::raster::render;
use lernr::sim::scene::{prepare, SimConfig};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        args.len() == 5,
        "usage: sim_gallery ASSETS SEED eval|train OUT.png"
    );
    let library = AssetLibrary::open(&args[1])?;
    let config = SimConfig {
        seed: args[2].parse()?,
        split: args[3].parse().map_err(anyhow::Error::msg)?,
        ..SimConfig::default()
    };
    let sim = prepare(&library, &config)?;
    let intr = config.intrinsics();
    let mut tiles = Vec::new();
    for o in &sim.layout.objects {
        let yaw = o.yaw_rad();
        // Stand in front of the object and look back at it (lernr yaw: view along (-sin, 0, -cos)).
        let d = o.size_m[2] / 2.0 + 1.6;
        let (x, z) = (o.center[0] + d * yaw.sin(), o.center[1] + d * yaw.cos());
        let pose = yaw_pose(x, 1.25, z, yaw);
        let f = render(&sim.world, &pose, &intr, 10.0);
        let mut img = image::RgbImage::from_fn(f.width as u32, f.height as u32, |px, py| {
            let c = f.rgb[(py as usize) * f.width + px as usize];
            image::Rgb([
                (c[0] * 255.0) as u8,
                (c[1] * 255.0) as u8,
                (c[2] * 255.0) as u8,
            ])
        });
        lernr::core::draw::draw_text(&mut img, 2, 2, &o.class.phrase(), 1, [255, 255, 0]);
        tiles.push(img);
    }
    lernr::core::draw::contact_sheet(&tiles, 8, 128, 3).save(&args[4])?;
    Ok(())
}
