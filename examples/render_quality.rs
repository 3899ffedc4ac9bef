//! The fast preview renderer against the exact one, on a fixed set of views of a map: PSNR and largest
//! error of the RGB, depth error, samples through the MLP and time per view (release build).
//!
//! ```text
//! cargo run --release --example render_quality -- MAP [VIEWS] [STRIDE] [OUT_DIR]
//! ```
//! VIEWS (default 24) views at the map's own frame poses, evenly over the walk, each also turned 90° left
//! (so that half the views look where the walk did not); STRIDE (default 4) is the coarse stride
//! ([`lernr::map::render::Sampling::CoarseToFine`]); 0 compares [`lernr::map::render::RenderMode::Fast`], the
//! preview `lernr go --fast-render` makes (half the rays per side, each sampled exactly, upsampled). The RNR weights are those the map records (or
//! `$LERNR_RNR_WEIGHTS`). With OUT_DIR, also `OUT_DIR/views.csv` (each view's frame, turn, PSNR, largest error and
//! depth error) and `OUT_DIR/worst.png`: the worst view exact | fast | |difference| × 4, scaled up 4×.

use std::time::Instant;

use lernr::map::load_map;
use lernr::map::render::{render_view_mode, render_view_with, RenderMode, Sampling};
use lernr::{Pose, RnrModel};

fn main() -> lernr::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(map_path) = args.first() else {
        eprintln!("usage: render_quality MAP [VIEWS] [STRIDE] [OUT_DIR]");
        std::process::exit(2);
    };
    let views: usize = args.get(1).and_then(|v| v.parse().ok()).unwrap_or(24);
    let stride: usize = args.get(2).and_then(|v| v.parse().ok()).unwrap_or(4);
    let out_dir = args.get(3).map(std::path::PathBuf::from);
    let map = load_map(std::path::Path::new(map_path))?;
    let model = RnrModel::load(&lernr::map::weights_for_map(&map, None)?)?;
    let n = map.frame_poses.len();
    let turn =
        nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::y_axis(), 90f64.to_radians());
    let mut turned = Pose::identity();
    turned.fixed_view_mut::<3, 3>(0, 0).copy_from(turn.matrix());
    let frame_of = |i: usize| (i / 2) * n / views.div_ceil(2).max(1);
    let poses: Vec<Pose> = (0..views)
        .map(|i| {
            let p = map.frame_poses[frame_of(i)];
            if i % 2 == 0 {
                p
            } else {
                p * turned
            }
        })
        .collect();
    let fast = Sampling::CoarseToFine { stride };
    let (mut t_exact, mut t_fast) = (0.0, 0.0);
    let (mut psnrs, mut max_err, mut depth_err, mut depth_max) = (Vec::new(), 0f32, 0f64, 0f32);
    let (mut s_exact, mut s_fast) = (0usize, 0usize);
    let mut rows = vec![
        "view,frame,turned_90_left,psnr_db,max_channel_error,depth_mean_abs_error_m".to_string(),
    ];
    let mut worst: Option<(f64, Vec<f32>, Vec<f32>, usize)> = None;
    for (i, pose) in poses.iter().enumerate() {
        let t = Instant::now();
        let a = render_view_with(&model, &map, pose, 64, Sampling::Exact)?;
        t_exact += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let b = if stride == 0 {
            render_view_mode(&model, &map, pose, 64, RenderMode::Fast)?
        } else {
            render_view_with(&model, &map, pose, 64, fast)?
        };
        t_fast += t.elapsed().as_secs_f64();
        s_exact += a.samples_evaluated;
        s_fast += b.samples_evaluated;
        let mse: f64 = a
            .rgb
            .iter()
            .zip(&b.rgb)
            .map(|(x, y)| ((x - y) as f64).powi(2))
            .sum::<f64>()
            / a.rgb.len() as f64;
        let psnr = if mse > 0.0 {
            -10.0 * mse.log10()
        } else {
            f64::INFINITY
        };
        psnrs.push(psnr);
        let mut view_max = 0f32;
        for (x, y) in a.rgb.iter().zip(&b.rgb) {
            view_max = view_max.max((x - y).abs());
        }
        max_err = max_err.max(view_max);
        let mut view_depth = 0f64;
        for (x, y) in a.depth_m.iter().zip(&b.depth_m) {
            view_depth += (x - y).abs() as f64;
            depth_max = depth_max.max((x - y).abs());
        }
        depth_err += view_depth;
        rows.push(format!(
            "{i},{},{},{psnr:.2},{view_max:.4},{:.4}",
            frame_of(i),
            i % 2 == 1,
            view_depth / a.depth_m.len() as f64
        ));
        if worst.as_ref().is_none_or(|(p, _, _, _)| psnr < *p) {
            worst = Some((psnr, a.rgb, b.rgb, a.rgb_res));
        }
    }
    if let (Some(dir), Some((_, exact, fast, side))) = (&out_dir, &worst) {
        let io = |path: &std::path::Path| {
            let path = path.to_path_buf();
            move |source| lernr::Error::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let csv = dir.join("views.csv");
        std::fs::write(&csv, rows.join("\n") + "\n").map_err(io(&csv))?;
        // exact | fast | |exact - fast| × 4, each at the RGB's resolution, then 4× nearest-neighbour.
        let (side, scale) = (*side, 4usize);
        let (w, h) = (3 * side * scale, side * scale);
        let plane = side * side;
        let mut strip = vec![0f32; 3 * w * h];
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    let (panel, sx, sy) =
                        (x / (side * scale), x % (side * scale) / scale, y / scale);
                    let at = c * plane + sy * side + sx;
                    strip[c * w * h + y * w + x] = match panel {
                        0 => exact[at],
                        1 => fast[at],
                        _ => 4.0 * (exact[at] - fast[at]).abs(),
                    };
                }
            }
        }
        lernr::core::image::save_rgb_png(&dir.join("worst.png"), &strip, h, w)?;
    }
    let k = poses.len() as f64;
    let mut sorted = psnrs.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let mean_psnr = psnrs.iter().filter(|p| p.is_finite()).sum::<f64>()
        / psnrs.iter().filter(|p| p.is_finite()).count().max(1) as f64;
    let what = if stride == 0 {
        "the fast preview (32 x 32 exact rays, upsampled)".to_string()
    } else {
        format!("coarse stride {stride}")
    };
    println!(
        "map {map_path}: {} views (64 x 64 rays), {what}",
        poses.len()
    );
    println!(
        "  exact: {:.3} s/view, {} samples/view",
        t_exact / k,
        s_exact / poses.len()
    );
    println!(
        "  fast:  {:.3} s/view, {} samples/view ({:.1} % of exact), {:.2}x faster",
        t_fast / k,
        s_fast / poses.len(),
        100.0 * s_fast as f64 / s_exact as f64,
        t_exact / t_fast
    );
    println!(
        "  RGB PSNR fast vs exact: mean {mean_psnr:.1} dB, worst view {:.1} dB, median {:.1} dB; largest error of \
         any pixel channel {max_err:.3} (RGB in [0, 1])",
        sorted[0],
        sorted[sorted.len() / 2]
    );
    println!(
        "  depth: mean |error| {:.4} m, largest {depth_max:.3} m",
        depth_err / (k * 64.0 * 64.0)
    );
    println!("  CPU: {}", lernr::core::cpu::describe());
    if let (Some(dir), Some(_)) = (&out_dir, &worst) {
        println!(
            "  per view: {}; worst view: {}",
            dir.join("views.csv").display(),
            dir.join("worst.png").display()
        );
    }
    Ok(())
}
