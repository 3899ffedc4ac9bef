//! Writes the four RGB-D frames of the RNR-Map reference fixture (`../shared/fixtures/rnr/large.safetensors`,
//! a box room rendered for the original code's tests) as a `lernr-trajectory/1` folder, so that a newcomer
//! can run `lernr build` / `lernr render` on real data without a simulator.
//!
//! `cargo run --release --example fixture_trajectory -- FIXTURE.safetensors OUT_DIR`

use lernr::core::geometry::pose::{rigid_inverse, Pose};
use lernr::core::geometry::Intrinsics;
use lernr::core::trajectory::{RgbdFrame, TrajectoryWriter};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (fixture, out) = match args.as_slice() {
        [_, f, o] => (f.clone(), o.clone()),
        _ => anyhow::bail!("usage: fixture_trajectory FIXTURE.safetensors OUT_DIR"),
    };
    let bytes = std::fs::read(&fixture)?;
    let st = safetensors::SafeTensors::deserialize(&bytes)?;
    let f32s = |name: &str| -> anyhow::Result<(Vec<usize>, Vec<f32>)> {
        let t = st.tensor(name)?;
        let v = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok((t.shape().to_vec(), v))
    };
    let (shape, rgb) = f32s("rgb")?;
    let (_, depth) = f32s("depth")?;
    let (_, rt) = f32s("Rt")?;
    let (frames, res) = (shape[0], shape[2]);
    let n = res * res;
    let mut writer = TrajectoryWriter::create(&out, Intrinsics::square_90deg(res as u32), 1000.0)?;
    for t in 0..frames {
        let frame = RgbdFrame {
            width: res,
            height: res,
            rgb: rgb[t * 3 * n..(t + 1) * 3 * n].to_vec(),
            // RNR's normalised depth (metres / 10) back to metres
            depth_m: depth[t * n..(t + 1) * n].iter().map(|d| d * 10.0).collect(),
        };
        let world_to_camera = Pose::from_fn(|r, c| rt[t * 16 + r * 4 + c] as f64);
        writer.push(&frame, &rigid_inverse(&world_to_camera))?;
    }
    let path = writer.finish()?;
    println!("wrote {frames} frames to {}", path.display());
    Ok(())
}
