//! Real-recording layouts in: a simulated walk written exactly as TUM RGB-D, Replica (NICE-SLAM) and ScanNet
//! (SensReader) store recordings — OpenCV camera axes, a z-up world for TUM and ScanNet, quaternions and
//! unsynchronised timestamps with ground truth at another rate for TUM, each format's depth scale, ScanNet's
//! colour/depth size mismatch — imported with `lernr import`, and checked against the same walk in lernr's
//! own conventions: the same `camera_to_map` poses and the same map. Also `--up auto`, `build --format`,
//! `build --extend`, and bad input refused with nothing written.

mod common;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use lernr::core::geometry::pose::{leveling_rotation, look_pose, Pose};
use lernr::core::geometry::Intrinsics;
use lernr::core::image::{rgb_to_image, save_depth_png};
use lernr::core::trajectory::{ImageSize, Trajectory, TrajectoryWriter};
use lernr::map::LatentMap;
use lernr::models::RnrModel;
use lernr::sim::catalog::AssetLibrary;
use lernr::sim::raster::{render, World};
use lernr::sim::scene::{prepare, to_rgbd, SimConfig};
use lernr::tasks::build::{build_map, extend_map, BuildConfig};
use nalgebra::{Matrix3, UnitQuaternion};

use common::{lernr, lernr_refuses, shared_dir};

const W: u32 = 64;
const H: u32 = 48;
const FRAMES: usize = 20;
const RGB_HZ: f64 = 30.0;
const T0: f64 = 1305031102.175304;
/// The TUM frame without depth within 0.02 s, and the one whose ground truth has a 0.1 s gap.
const TUM_NO_DEPTH: usize = 7;
const TUM_GT_GAP: usize = 12;
/// The ScanNet frame whose pose is lost (-inf).
const SCANNET_LOST: usize = 5;

fn camera(scale: u32) -> Intrinsics {
    let (w, h) = (W * scale, H * scale);
    Intrinsics {
        width: w,
        height: h,
        fx: w as f64 / 2.0,
        fy: w as f64 / 2.0,
        cx: w as f64 / 2.0,
        cy: h as f64 / 2.0,
    }
}

/// OpenGL camera axes (lernr) ↔ OpenCV (the datasets): flip y and z.
fn flip() -> Pose {
    Pose::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0))
}

/// The y-up world of the walk seen from a z-up world: the rotation taking +y to +z.
fn z_up_from_y_up() -> Pose {
    let mut t = Pose::identity();
    let level: Matrix3<f64> = leveling_rotation(&[0.0, 0.0, 1.0]);
    t.fixed_view_mut::<3, 3>(0, 0).copy_from(&level.transpose());
    t
}

/// A walk whose motion is exactly what TUM's interpolation assumes between any two instants: constant
/// velocity and constant turn rate about up, at a fixed downward pitch, so interpolated poses are exact.
struct Walk {
    world: World,
    start: (f64, f64, f64),
    _assets: tempfile::TempDir,
}

impl Walk {
    fn new() -> Walk {
        let assets = tempfile::tempdir().unwrap();
        common::tiny_assets::write_tiny_assets(assets.path());
        let library = AssetLibrary::open(assets.path()).unwrap();
        let mut config = SimConfig {
            seed: 4,
            ..SimConfig::default()
        };
        config.walk.frames = 2;
        let sim = prepare(&library, &config).unwrap();
        let s = &sim.states[0];
        Walk {
            world: sim.world,
            start: (s.x, s.z, s.yaw_rad),
            _assets: assets,
        }
    }

    /// `camera_to_world` (lernr axes, y-up world) at `t` seconds after the first frame.
    fn pose_at(&self, t: f64) -> Pose {
        let (x, z, yaw) = self.start;
        let yaw_t = yaw + 0.8 * t;
        let (dx, dz) = (-yaw.sin(), -yaw.cos());
        look_pose(x + 0.3 * t * dx, 1.25, z + 0.3 * t * dz, yaw_t, -0.35)
    }

    fn rgb_time(i: usize) -> f64 {
        i as f64 / RGB_HZ
    }

    fn frame(&self, i: usize, scale: u32) -> lernr::core::trajectory::RgbdFrame {
        let pose = self.pose_at(Walk::rgb_time(i));
        to_rgbd(&render(&self.world, &pose, &camera(scale), 10.0))
    }
}

fn save_rgb(path: &Path, frame: &lernr::core::trajectory::RgbdFrame) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    rgb_to_image(&frame.rgb, frame.height, frame.width)
        .save(path)
        .unwrap();
}

fn save_depth(path: &Path, frame: &lernr::core::trajectory::RgbdFrame, scale: f64) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    save_depth_png(path, &frame.depth_m, frame.height, frame.width, scale).unwrap();
}

fn matrix_lines(p: &Pose) -> String {
    (0..4)
        .map(|r| {
            (0..4)
                .map(|c| format!("{:.12e}", p[(r, c)]))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The walk as TUM RGB-D stores it; returns the frames a correct reader keeps (with their files).
fn write_tum(walk: &Walk, dir: &Path) -> Vec<(usize, PathBuf, PathBuf)> {
    let (mut rgb_txt, mut depth_txt) = (
        "# color images\n# file: 'rgbd_dataset_test.bag'\n# timestamp filename\n".to_string(),
        "# depth maps\n# file: 'rgbd_dataset_test.bag'\n# timestamp filename\n".to_string(),
    );
    // Ground truth at 100 Hz on its own clock, in a z-up world, the optical centre in OpenCV axes, with a gap
    // of 0.118 s around frame TUM_GT_GAP.
    let mut gt = "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n".to_string();
    let gap = T0 + Walk::rgb_time(TUM_GT_GAP);
    let mut stamps = Vec::new();
    let mut k = 0;
    loop {
        let g: f64 = format!("{:.4}", T0 - 0.05 + 0.0035 + 0.01 * k as f64)
            .parse()
            .unwrap();
        k += 1;
        if g > T0 + Walk::rgb_time(FRAMES) + 0.05 {
            break;
        }
        if g > gap - 0.115 && g < gap + 0.003 {
            continue;
        }
        stamps.push(g);
        let p = z_up_from_y_up() * walk.pose_at(g - T0) * flip();
        let r = nalgebra::Rotation3::from_matrix_unchecked(p.fixed_view::<3, 3>(0, 0).into_owned());
        let q = UnitQuaternion::from_rotation_matrix(&r);
        writeln!(
            gt,
            "{g:.4} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
            p[(0, 3)],
            p[(1, 3)],
            p[(2, 3)],
            q.i,
            q.j,
            q.k,
            q.w
        )
        .unwrap();
    }
    // The benchmark's rule: a pose needs ground truth on both sides within 0.1 s.
    let bracketed = |t: f64| {
        let before = stamps
            .iter()
            .copied()
            .filter(|g| *g <= t)
            .fold(f64::NAN, f64::max);
        let after = stamps
            .iter()
            .copied()
            .filter(|g| *g >= t)
            .fold(f64::NAN, f64::min);
        t - before <= 0.1 && after - t <= 0.1
    };
    let mut kept = Vec::new();
    for i in 0..FRAMES {
        let t = T0 + Walk::rgb_time(i);
        let frame = walk.frame(i, 1);
        let rgb = dir.join(format!("rgb/{t:.6}.png"));
        save_rgb(&rgb, &frame);
        writeln!(rgb_txt, "{t:.6} rgb/{t:.6}.png").unwrap();
        if i == TUM_NO_DEPTH {
            continue;
        }
        // Depth stamped up to 8 ms apart from its colour image, as the Kinect's two streams are.
        let td = t + 0.004 * (i % 3) as f64 - 0.002;
        let depth = dir.join(format!("depth/{td:.6}.png"));
        save_depth(&depth, &frame, 5000.0);
        writeln!(depth_txt, "{td:.6} depth/{td:.6}.png").unwrap();
        if bracketed(t) {
            kept.push((i, rgb, depth));
        }
    }
    assert!(!bracketed(gap), "the gap is wide enough");
    std::fs::write(dir.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(dir.join("depth.txt"), depth_txt).unwrap();
    std::fs::write(dir.join("groundtruth.txt"), gt).unwrap();
    kept
}

/// The walk as NICE-SLAM distributes Replica (JPEG colour, depth at 6553.5 units per metre, row-major 4 × 4
/// camera-to-world per line in OpenCV axes, the walk's own y-up world).
fn write_replica(walk: &Walk, dir: &Path) -> Vec<(usize, PathBuf, PathBuf)> {
    let mut traj = String::new();
    let mut kept = Vec::new();
    for i in 0..FRAMES {
        let frame = walk.frame(i, 1);
        let rgb = dir.join(format!("results/frame{i:06}.jpg"));
        let depth = dir.join(format!("results/depth{i:06}.png"));
        save_rgb(&rgb, &frame);
        save_depth(&depth, &frame, 6553.5);
        let p = walk.pose_at(Walk::rgb_time(i)) * flip();
        let row: Vec<String> = (0..16)
            .map(|k| format!("{:.12e}", p[(k / 4, k % 4)]))
            .collect();
        writeln!(traj, "{}", row.join(" ")).unwrap();
        kept.push((i, rgb, depth));
    }
    std::fs::write(dir.join("traj.txt"), traj).unwrap();
    let c = camera(1);
    std::fs::write(
        dir.join("cam_params.json"),
        format!(
            r#"{{"camera": {{"w": {}, "h": {}, "fx": {}, "fy": {}, "cx": {}, "cy": {}, "scale": 6553.5}}}}"#,
            c.width, c.height, c.fx, c.fy, c.cx, c.cy
        ),
    )
    .unwrap();
    kept
}

/// The walk as ScanNet's SensReader exports a scene: colour JPEG at twice the depth's size, depth PNG in
/// millimetres, one pose file per frame (z-up world, OpenCV axes; one lost, -inf), both intrinsics.
fn write_scannet(walk: &Walk, dir: &Path) -> Vec<(usize, PathBuf, PathBuf)> {
    let mut kept = Vec::new();
    for i in 0..FRAMES {
        let colour = walk.frame(i, 2);
        let frame = walk.frame(i, 1);
        let rgb = dir.join(format!("color/{i}.jpg"));
        let depth = dir.join(format!("depth/{i}.png"));
        save_rgb(&rgb, &colour);
        save_depth(&depth, &frame, 1000.0);
        std::fs::create_dir_all(dir.join("pose")).unwrap();
        let text = if i == SCANNET_LOST {
            ["-inf -inf -inf -inf"; 4].join("\n")
        } else {
            matrix_lines(&(z_up_from_y_up() * walk.pose_at(Walk::rgb_time(i)) * flip()))
        };
        std::fs::write(dir.join(format!("pose/{i}.txt")), text + "\n").unwrap();
        if i != SCANNET_LOST {
            kept.push((i, rgb, depth));
        }
    }
    std::fs::create_dir_all(dir.join("intrinsic")).unwrap();
    for (name, c) in [("color", camera(2)), ("depth", camera(1))] {
        let mut k = Pose::identity();
        k[(0, 0)] = c.fx;
        k[(1, 1)] = c.fy;
        k[(0, 2)] = c.cx;
        k[(1, 2)] = c.cy;
        std::fs::write(
            dir.join(format!("intrinsic/intrinsic_{name}.txt")),
            matrix_lines(&k),
        )
        .unwrap();
    }
    kept
}

/// The same frames (the same files) with their poses in lernr's conventions: OpenGL axes, y-up world.
fn write_native(
    walk: &Walk,
    kept: &[(usize, PathBuf, PathBuf)],
    depth_scale: f64,
    rgb_size: Option<ImageSize>,
    dir: &Path,
) -> Trajectory {
    let mut w = TrajectoryWriter::create(dir, camera(1), depth_scale).unwrap();
    if let Some(size) = rgb_size {
        w = w.with_rgb_size(size);
    }
    for (i, rgb, depth) in kept {
        w.copy_frame(rgb, depth, &walk.pose_at(Walk::rgb_time(*i)), None)
            .unwrap();
    }
    w.finish().unwrap();
    Trajectory::open(dir).unwrap()
}

fn model() -> Option<RnrModel> {
    let shared = shared_dir()?;
    Some(RnrModel::load(shared.join("models/rnr/autoenc_large.ckpt")).unwrap())
}

fn build(model: &RnrModel, trajectory: &Trajectory) -> LatentMap {
    build_map(trajectory, model, None, &BuildConfig::default(), &|_, _| {}).unwrap()
}

/// Largest difference between the maps' `camera_to_map` poses.
fn pose_diff(a: &LatentMap, b: &LatentMap) -> f64 {
    assert_eq!(a.frame_poses.len(), b.frame_poses.len(), "frame count");
    a.frame_poses
        .iter()
        .zip(&b.frame_poses)
        .map(|(p, q)| (p - q).abs().max())
        .fold(0.0, f64::max)
}

fn assert_same_map(name: &str, imported: &LatentMap, native: &LatentMap) {
    let d_pose = pose_diff(imported, native);
    let d_rnr = common::max_abs_diff(&imported.rnr, &native.rnr);
    let counts_differ = imported
        .rnr_count
        .iter()
        .zip(&native.rnr_count)
        .filter(|(a, b)| a != b)
        .count();
    eprintln!(
        "{name}: {} frames, camera_to_map max|diff| {d_pose:.2e}, latents max|diff| {d_rnr:.2e}, cells whose count differs {counts_differ}",
        imported.frame_poses.len()
    );
    assert!(d_pose < 1e-5, "{name}: camera_to_map differs by {d_pose}");
    assert_eq!(counts_differ, 0, "{name}: latent counts");
    assert!(d_rnr < 1e-6, "{name}: latents differ by {d_rnr}");
    assert_eq!(
        imported.heights, native.heights,
        "{name}: height statistics"
    );
    assert!(
        imported.observed_cells() > 50,
        "{name}: the walk sees the room"
    );
}

fn import(format: &str, src: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "import",
        format,
        src.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    lernr(&args);
}

fn intrinsics_arg() -> String {
    let c = camera(1);
    format!("{},{},{},{}", c.fx, c.fy, c.cx, c.cy)
}

#[test]
fn tum_round_trip_and_up_auto() {
    let walk = Walk::new();
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("rgbd_dataset_test");
    let kept = write_tum(&walk, &src);
    let out = tmp.path().join("tum-traj");
    import(
        "tum",
        &src,
        &out,
        &["--intrinsics", &intrinsics_arg(), "--up", "+z"],
    );
    let imported = Trajectory::open(&out).unwrap();
    let report = std::fs::read_to_string(out.join("import.json")).unwrap();
    let gap_skips = FRAMES - 1 - kept.len();
    assert!(gap_skips >= 1);
    assert_eq!(
        imported.len(),
        kept.len(),
        "a frame without depth and {gap_skips} in the ground-truth gap are skipped: {report}"
    );
    assert_eq!(imported.world_up, Some([0.0, 0.0, 1.0]));
    assert_eq!(imported.depth_scale, 5000.0);
    assert!(
        report.contains("0.02 s") && report.contains("0.1 s"),
        "{report}"
    );
    let Some(model) = model() else { return };
    let native = write_native(&walk, &kept, 5000.0, None, &tmp.path().join("native"));
    let native_map = build(&model, &native);
    let tum_map = build(&model, &imported);
    assert_same_map("tum", &tum_map, &native_map);

    // --up auto finds the floor, within 1° of +z, and gives the same map frame as --up +z.
    let auto = tmp.path().join("tum-auto");
    import("tum", &src, &auto, &["--intrinsics", &intrinsics_arg()]);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(auto.join("import.json")).unwrap()).unwrap();
    let normal: Vec<f64> = summary["up_estimate"]["floor_normal"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let angle = normal[2].clamp(-1.0, 1.0).acos().to_degrees();
    eprintln!("tum --up auto: floor normal {normal:?}, {angle:.3}° from +z; {summary:#}");
    assert!(angle < 1.0, "up recovered within {angle}°");
    let auto_traj = Trajectory::open(&auto).unwrap();
    assert_eq!(auto_traj.world_up, Some([0.0, 0.0, 1.0]));
    assert_eq!(build(&model, &auto_traj).map_to_world, tum_map.map_to_world);

    // The reader as a library: a map straight from the recording (up estimated) equals the imported one's.
    let opts = lernr::core::datasets::ReadOptions {
        intrinsics: Some([32.0, 32.0, 32.0, 24.0]),
        ..Default::default()
    };
    let (direct, _) = lernr::core::datasets::read_recording(
        lernr::core::datasets::DatasetFormat::Tum,
        &src,
        &opts,
    )
    .unwrap();
    let direct_map = build_map(
        &direct,
        &model,
        None,
        &BuildConfig {
            up: Some(lernr::core::up::UpChoice::Auto),
            ..BuildConfig::default()
        },
        &|_, _| {},
    )
    .unwrap();
    assert!(
        direct_map.world_up.estimate.is_some(),
        "the estimate is recorded in the map"
    );
    assert_eq!(direct_map.map_to_world, tum_map.map_to_world);
    assert_eq!(direct_map.rnr, tum_map.rnr);

    // --camera-height auto: the floor is where the navigation statistics put it.
    let floor_map = build_map(
        &imported,
        &model,
        None,
        &BuildConfig {
            camera_height_from_floor: true,
            ..BuildConfig::default()
        },
        &|_, _| {},
    )
    .unwrap();
    let h = floor_map.height_config.camera_height_m;
    assert!((h - 1.25).abs() < 0.02, "camera height from the floor: {h}");
}

#[test]
fn replica_round_trip() {
    let walk = Walk::new();
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("room0");
    let kept = write_replica(&walk, &src);
    let out = tmp.path().join("replica-traj");
    import("replica", &src, &out, &["--up", "+y"]);
    let imported = Trajectory::open(&out).unwrap();
    assert_eq!(imported.len(), FRAMES);
    assert_eq!(imported.depth_scale, 6553.5);
    assert_eq!(
        imported.intrinsics,
        camera(1),
        "intrinsics from cam_params.json"
    );
    let Some(model) = model() else { return };
    let native = write_native(&walk, &kept, 6553.5, None, &tmp.path().join("native"));
    assert_same_map(
        "replica",
        &build(&model, &imported),
        &build(&model, &native),
    );
}

#[test]
fn scannet_round_trip_and_extend() {
    let walk = Walk::new();
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("scene0000_00");
    let kept = write_scannet(&walk, &src);
    let out = tmp.path().join("scannet-traj");
    import("scannet", &src, &out, &["--up", "+z"]);
    let imported = Trajectory::open(&out).unwrap();
    assert_eq!(imported.len(), FRAMES - 1, "the lost pose is skipped");
    assert_eq!(
        imported.intrinsics,
        camera(1),
        "the depth camera's intrinsics"
    );
    assert_eq!(
        imported.rgb_size,
        Some(ImageSize {
            width: 2 * W,
            height: 2 * H
        })
    );
    let frame = imported.load_frame(0).unwrap();
    assert_eq!(
        (frame.width, frame.height),
        (W as usize, H as usize),
        "colour resized to the depth frame"
    );
    let Some(model) = model() else { return };
    let native = write_native(
        &walk,
        &kept,
        1000.0,
        Some(ImageSize {
            width: 2 * W,
            height: 2 * H,
        }),
        &tmp.path().join("native"),
    );
    let whole = build(&model, &imported);
    assert_same_map("scannet", &whole, &build(&model, &native));

    // The map of the first half, extended with the second half, is the map of the whole walk.
    let half = imported.len() / 2;
    let mut first = imported.clone();
    first.frames.truncate(half);
    let mut second = imported.clone();
    second.frames.drain(..half);
    let map_path = tmp.path().join("half.safetensors");
    lernr::map::save_map(&build(&model, &first), &map_path).unwrap();
    let extended = extend_map(
        lernr::map::load_map(&map_path).unwrap(),
        &second,
        &model,
        None,
        8,
        &|_, _| {},
    )
    .unwrap();
    assert_eq!(extended.frame_poses, whole.frame_poses);
    assert_eq!(extended.rnr_count, whole.rnr_count);
    assert!(common::max_abs_diff(&extended.rnr, &whole.rnr) < 1e-6);
    assert_eq!(extended.heights, whole.heights);
    // The same through the command line: build the first half, extend it with the second.
    let weights = shared_dir().unwrap().join("models/rnr/autoenc_large.ckpt");
    let (first_dir, second_dir) = (tmp.path().join("first"), tmp.path().join("second"));
    for (dir, part) in [(&first_dir, &first), (&second_dir, &second)] {
        let mut w = TrajectoryWriter::create(dir, part.intrinsics, part.depth_scale)
            .unwrap()
            .with_world_up(part.world_up.unwrap())
            .unwrap()
            .with_rgb_size(part.rgb_size.unwrap());
        for f in &part.frames {
            w.copy_frame(&f.rgb_path, &f.depth_path, &f.camera_to_world, None)
                .unwrap();
        }
        w.finish().unwrap();
    }
    let cli_map = tmp.path().join("cli.safetensors");
    let path = |p: &Path| p.to_str().unwrap().to_string();
    lernr(&[
        "build",
        &path(&first_dir),
        "-o",
        &path(&cli_map),
        "--weights",
        &path(&weights),
        "--no-vl",
    ]);
    lernr(&[
        "build",
        &path(&second_dir),
        "--extend",
        &path(&cli_map),
        "--weights",
        &path(&weights),
        "--no-vl",
    ]);
    let cli_extended = lernr::map::load_map(&cli_map).unwrap();
    assert_eq!(cli_extended.rnr, extended.rnr, "lernr build --extend");
    assert_eq!(cli_extended.frame_poses.len(), whole.frame_poses.len());
    common::lernr_refuses(
        &[
            "build",
            &path(&second_dir),
            "--extend",
            &path(&cli_map),
            "--weights",
            &path(&shared_dir().unwrap().join("models/rnr/autoenc_small.ckpt")),
            "--no-vl",
        ],
        "RNR weights",
    );
    // A map built with other weights is refused.
    let mut other = build(&model, &first);
    other.rnr_weights.as_mut().unwrap().tensors_sha256 = "0123456789abcdef".into();
    let e = extend_map(other, &second, &model, None, 8, &|_, _| {})
        .expect_err("other weights are refused")
        .to_string();
    assert!(e.contains("other") || e.contains("weights"), "{e}");
}

/// A small TUM recording to break.
fn tum_fixture(dir: &Path) {
    let walk = Walk::new();
    write_tum(&walk, dir);
}

fn refuses_and_writes_nothing(src: &Path, out: &Path, says: &str) {
    lernr_refuses(
        &[
            "import",
            "tum",
            src.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--up",
            "+z",
        ],
        says,
    );
    assert!(
        !out.exists(),
        "nothing is written when the import fails ({says})"
    );
    let leftovers: Vec<_> = std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".partial"))
        .collect();
    assert!(leftovers.is_empty(), "no partial folder is left ({says})");
}

#[test]
fn bad_recordings_are_refused_naming_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good");
    tum_fixture(&good);
    let out = tmp.path().join("out");
    let copy = |name: &str| -> PathBuf {
        let dir = tmp.path().join(name);
        copy_dir(&good, &dir);
        dir
    };

    let no_rgb = copy("no-rgb");
    std::fs::remove_file(no_rgb.join("rgb.txt")).unwrap();
    refuses_and_writes_nothing(&no_rgb, &out, "rgb.txt");

    let bad_line = copy("bad-line");
    let text = std::fs::read_to_string(bad_line.join("groundtruth.txt")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[4] = "1305031102.1 1.0 2.0 three 0 0 0 1".into();
    std::fs::write(bad_line.join("groundtruth.txt"), lines.join("\n")).unwrap();
    refuses_and_writes_nothing(&bad_line, &out, "groundtruth.txt:5");

    let non_unit = copy("non-unit");
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let fields: Vec<&str> = lines[6].split_whitespace().collect();
    lines[6] = format!("{} 0 0 0 0.5 0.5 0.5 0.9", fields[0]);
    std::fs::write(non_unit.join("groundtruth.txt"), lines.join("\n")).unwrap();
    refuses_and_writes_nothing(&non_unit, &out, "groundtruth.txt:7");

    let unsynced = copy("unsynced");
    let depth = std::fs::read_to_string(unsynced.join("depth.txt")).unwrap();
    let shifted: String = depth
        .lines()
        .map(|l| match l.split_once(' ') {
            Some((t, f)) if !l.starts_with('#') => {
                format!("{:.6} {f}\n", t.parse::<f64>().unwrap() + 5.0)
            }
            _ => format!("{l}\n"),
        })
        .collect();
    std::fs::write(unsynced.join("depth.txt"), shifted).unwrap();
    refuses_and_writes_nothing(&unsynced, &out, "0.02 s");

    let wrong_size = copy("wrong-size");
    let rgb_list = std::fs::read_to_string(wrong_size.join("rgb.txt")).unwrap();
    let third = rgb_list
        .lines()
        .filter(|l| !l.starts_with('#'))
        .nth(3)
        .unwrap()
        .split_whitespace()
        .nth(1)
        .unwrap()
        .to_string();
    image::RgbImage::new(W + 2, H)
        .save(wrong_size.join(&third))
        .unwrap();
    refuses_and_writes_nothing(&wrong_size, &out, &third);

    let eight_bit = copy("eight-bit");
    for entry in std::fs::read_dir(eight_bit.join("depth")).unwrap() {
        image::GrayImage::new(W, H)
            .save(entry.unwrap().path())
            .unwrap();
    }
    refuses_and_writes_nothing(&eight_bit, &out, "16-bit");

    // Parent folders the import created are gone when it fails; a folder named like its partial one is not its.
    let nested = tmp.path().join("new/parents/out");
    let decoy = tmp.path().join(".out.partial-1");
    std::fs::create_dir_all(&decoy).unwrap();
    std::fs::write(decoy.join("mine.txt"), "user data").unwrap();
    lernr_refuses(
        &[
            "import",
            "tum",
            wrong_size.to_str().unwrap(),
            "-o",
            nested.to_str().unwrap(),
            "--up",
            "+z",
        ],
        &third,
    );
    assert!(
        !tmp.path().join("new").exists(),
        "created parents are removed"
    );
    lernr_refuses(
        &[
            "import",
            "tum",
            wrong_size.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--up",
            "+z",
        ],
        &third,
    );
    assert!(
        decoy.join("mine.txt").is_file(),
        "a folder the import did not create is left alone"
    );
    std::fs::remove_dir_all(&decoy).unwrap();

    // An existing output folder is never overwritten.
    std::fs::create_dir_all(&out).unwrap();
    lernr_refuses(
        &[
            "import",
            "tum",
            good.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ],
        "exists",
    );
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[test]
fn center_crop_encodes_the_centred_square_with_its_camera() {
    let walk = Walk::new();
    let Some(model) = model() else { return };
    let frames: Vec<_> = (0..6)
        .map(|i| (walk.frame(i, 1), walk.pose_at(Walk::rgb_time(i))))
        .collect();
    let build = |framing, intrinsics: Intrinsics, frames: &[(lernr::RgbdFrame, Pose)]| {
        let mut b = lernr::MapBuilder::new(
            &model,
            intrinsics,
            &frames[0].1,
            lernr::GridSpec::default(),
            lernr::HeightConfig::default(),
            lernr::FusionMode::Mean,
        )
        .unwrap()
        .with_encoder_framing(framing)
        .unwrap();
        b.add_frames(frames).unwrap();
        b.finish()
    };
    let cropped_map = build(lernr::map::EncoderFraming::CenterCrop, camera(1), &frames);
    // The same frames cut to their centred 48 × 48 square by hand, with the principal point moved by the cut.
    let (side, col) = (H as usize, ((W - H) / 2) as usize);
    let squares: Vec<_> = frames
        .iter()
        .map(|(f, p)| {
            let w = f.width;
            let mut rgb = Vec::new();
            for c in 0..3 {
                for y in 0..side {
                    let start = c * w * f.height + y * w + col;
                    rgb.extend_from_slice(&f.rgb[start..start + side]);
                }
            }
            let depth_m = (0..side)
                .flat_map(|y| f.depth_m[y * w + col..y * w + col + side].to_vec())
                .collect();
            let frame = lernr::RgbdFrame {
                width: side,
                height: side,
                rgb,
                depth_m,
            };
            (frame, *p)
        })
        .collect();
    let square_camera = Intrinsics {
        width: H,
        height: H,
        cx: camera(1).cx - col as f64,
        ..camera(1)
    };
    let square_map = build(lernr::map::EncoderFraming::Stretch, square_camera, &squares);
    assert_eq!(cropped_map.rnr_count, square_map.rnr_count);
    assert_eq!(cropped_map.rnr, square_map.rnr);
    // Heights still read the whole frame: more points than the square alone.
    let points = |m: &LatentMap| m.heights.point_count.iter().map(|&n| n as u64).sum::<u64>();
    assert!(points(&cropped_map) > points(&square_map));
    // And the stretched map of the whole frame is another map.
    let stretched = build(lernr::map::EncoderFraming::Stretch, camera(1), &frames);
    assert_ne!(stretched.rnr, cropped_map.rnr);
}

#[test]
fn simulator_cameras_of_any_shape_and_field_of_view() {
    let c = SimConfig {
        width_px: 160,
        height_px: 120,
        hfov_deg: 60.0,
        ..SimConfig::default()
    }
    .intrinsics();
    let f = 80.0 / 30f64.to_radians().tan();
    assert!((c.fx - f).abs() < 1e-9 && c.fy == c.fx, "{c:?}");
    assert_eq!((c.width, c.height, c.cx, c.cy), (160, 120, 80.0, 60.0));
    assert_eq!(
        SimConfig::default().intrinsics(),
        Intrinsics::square_90deg(128)
    );
    // The command line: a 4:3 walk at 60°.
    let assets = tempfile::tempdir().unwrap();
    common::tiny_assets::write_tiny_assets(assets.path());
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("walk");
    lernr(&[
        "sim",
        "--assets",
        assets.path().to_str().unwrap(),
        "--frames",
        "3",
        "--width",
        "40",
        "--height",
        "30",
        "--hfov",
        "60",
        "-o",
        dir.to_str().unwrap(),
    ]);
    let t = Trajectory::open(&dir).unwrap();
    assert_eq!((t.intrinsics.width, t.intrinsics.height), (40, 30));
    assert!((t.intrinsics.fx - 20.0 / 30f64.to_radians().tan()).abs() < 1e-9);
    let frame = t.load_frame(0).unwrap();
    assert_eq!((frame.width, frame.height), (40, 30));
}

/// The household model when its files are there (`scripts/fetch-*.sh`); under CI a missing model fails.
fn household() -> Option<Box<dyn lernr::VisionLanguage>> {
    match lernr::VlSource::household_default().load() {
        Ok(vl) => Some(vl),
        Err(e) if std::env::var("CI").is_ok_and(|v| v == "true") => {
            panic!("the household model is needed under CI: {e}")
        }
        Err(e) => {
            eprintln!("skipping: no household model ({e})");
            None
        }
    }
}

#[test]
fn batches_and_extension_give_the_map_of_all_frames_with_language_channels() {
    let walk = Walk::new();
    let Some(model) = model() else { return };
    let Some(vl) = household() else { return };
    assert_eq!(vl.patch_weighting(), lernr::vl::PatchWeighting::Confidence);
    let frames: Vec<_> = (0..10)
        .map(|i| (walk.frame(i, 1), walk.pose_at(Walk::rgb_time(i))))
        .collect();
    let builder = || {
        lernr::MapBuilder::new(
            &model,
            camera(1),
            &frames[0].1,
            lernr::GridSpec::default(),
            lernr::HeightConfig::default(),
            lernr::FusionMode::Mean,
        )
        .unwrap()
        .with_vision_language(vl.as_ref(), lernr::VlMode::Dense)
        .unwrap()
    };
    // All ten frames in one batch, and one by one (as a live robot adds them).
    let mut all = builder();
    all.add_frames(&frames).unwrap();
    let all = all.finish();
    let mut one_by_one = builder();
    for (f, p) in &frames {
        one_by_one.add_frame(f.clone(), *p).unwrap();
    }
    let one_by_one = one_by_one.finish();
    assert_eq!(
        one_by_one.rnr, all.rnr,
        "batching does not change the codes"
    );
    assert_eq!(one_by_one.vl, all.vl, "nor the language channels");
    // Four frames, saved and loaded, then the other six: the map of all ten, weight sums included.
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("four.safetensors");
    let mut four = builder();
    four.add_frames(&frames[..4]).unwrap();
    lernr::save_map(&four.finish(), &path).unwrap();
    let loaded = lernr::load_map(&path).unwrap();
    let mut resumed =
        lernr::MapBuilder::resume(&model, camera(1), loaded, Some(vl.as_ref())).unwrap();
    resumed.add_frames(&frames[4..]).unwrap();
    let resumed = resumed.finish();
    assert_eq!(resumed.rnr, all.rnr);
    let (a, b) = (resumed.vl.as_ref().unwrap(), all.vl.as_ref().unwrap());
    assert_eq!(a.count, b.count);
    assert!(common::max_abs_diff(&a.weight_sum, &b.weight_sum) < 1e-5);
    assert!(common::max_abs_diff(&a.data, &b.data) < 1e-6);
    // Without the language model that built the channels, or with the weight sums lost, extending is refused.
    let reload = || lernr::load_map(&path).unwrap();
    let e = lernr::MapBuilder::resume(&model, camera(1), reload(), None)
        .err()
        .expect("the channels need their model")
        .to_string();
    assert!(e.contains("vision-language"), "{e}");
    let mut old = reload();
    old.vl.as_mut().unwrap().weight_sum.clear();
    let e = lernr::MapBuilder::resume(&model, camera(1), old, Some(vl.as_ref()))
        .err()
        .expect("a weighted map without weight sums")
        .to_string();
    assert!(e.contains("weight sums"), "{e}");
}
