//! Bad input is rejected with an error that names the file, frame or tensor and what was expected.

mod common;

use std::path::Path;

use lernr::core::geometry::pose::Pose;
use lernr::core::geometry::{GridSpec, Intrinsics};
use lernr::core::trajectory::{RgbdFrame, Trajectory, TrajectoryWriter};
use lernr::map::{load_map, save_map, HeightConfig, LatentMap};
use lernr::models::RnrModel;
use lernr::Error;

fn small_frame(w: usize, h: usize) -> RgbdFrame {
    RgbdFrame {
        width: w,
        height: h,
        rgb: vec![0.5; 3 * w * h],
        depth_m: vec![2.0; w * h],
    }
}

/// A valid 2-frame trajectory of 8 × 8 frames.
fn valid_trajectory(dir: &Path) {
    let mut w = TrajectoryWriter::create(dir, Intrinsics::square_90deg(8), 1000.0).unwrap();
    w.push(&small_frame(8, 8), &Pose::identity()).unwrap();
    w.push(&small_frame(8, 8), &Pose::identity()).unwrap();
    w.finish().unwrap();
}

fn edit_json(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = dir.join("trajectory.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
}

fn open_err(dir: &Path) -> String {
    match Trajectory::open(dir) {
        Ok(_) => panic!("expected {} to be rejected", dir.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn valid_trajectory_round_trips() {
    let tmp = tempfile::tempdir().unwrap();
    valid_trajectory(tmp.path());
    let t = Trajectory::open(tmp.path()).unwrap();
    assert_eq!(t.len(), 2);
    let f = t.load_frame(1).unwrap();
    assert_eq!((f.width, f.height), (8, 8));
    assert!(f.depth_m.iter().all(|d| (*d - 2.0).abs() < 1e-6));
    assert!(f.rgb.iter().all(|v| (*v - 128.0 / 255.0).abs() < 1e-6));
}

#[test]
fn missing_json_and_wrong_format() {
    let tmp = tempfile::tempdir().unwrap();
    assert!(open_err(tmp.path()).contains("trajectory.json"));
    valid_trajectory(tmp.path());
    edit_json(tmp.path(), |v| v["format"] = "lernr-trajectory/9".into());
    assert!(open_err(tmp.path()).contains("expected 'lernr-trajectory/1'"));
}

#[test]
fn empty_trajectory() {
    let tmp = tempfile::tempdir().unwrap();
    valid_trajectory(tmp.path());
    edit_json(tmp.path(), |v| v["frames"] = serde_json::json!([]));
    assert!(open_err(tmp.path()).contains("no frames"));
}

#[test]
fn missing_frame_file() {
    let tmp = tempfile::tempdir().unwrap();
    valid_trajectory(tmp.path());
    std::fs::remove_file(tmp.path().join("depth/000001.png")).unwrap();
    let e = open_err(tmp.path());
    assert!(
        e.contains("frame 1") && e.contains("000001.png") && e.contains("missing"),
        "{e}"
    );
}

#[test]
fn bad_poses() {
    let tmp = tempfile::tempdir().unwrap();
    valid_trajectory(tmp.path());
    edit_json(tmp.path(), |v| {
        v["frames"][1]["camera_to_world"][0] = 2.0.into()
    });
    let e = open_err(tmp.path());
    assert!(e.contains("frame 1") && e.contains("orthonormal"), "{e}");
    edit_json(tmp.path(), |v| {
        v["frames"][1]["camera_to_world"] =
            serde_json::json!([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0])
    });
    assert!(open_err(tmp.path()).contains("expected 16 numbers"));
    edit_json(tmp.path(), |v| {
        v["frames"][0]["camera_to_world"][3] = "NaN".into()
    });
    assert!(open_err(tmp.path()).contains("invalid JSON"));
    let mut nan = Pose::identity();
    nan[(0, 3)] = f64::NAN;
    assert!(
        matches!(lernr::core::geometry::pose::validate_rigid(&nan), Err(Error::Pose(m)) if m.contains("non-finite"))
    );
}

#[test]
fn size_mismatch_and_8bit_depth() {
    let tmp = tempfile::tempdir().unwrap();
    valid_trajectory(tmp.path());
    image::RgbImage::new(9, 8)
        .save(tmp.path().join("rgb/000000.png"))
        .unwrap();
    let t = Trajectory::open(tmp.path()).unwrap();
    let e = t.load_frame(0).unwrap_err().to_string();
    assert!(
        e.contains("frame 0") && e.contains("9x8") && e.contains("8x8"),
        "{e}"
    );
    image::GrayImage::new(8, 8)
        .save(tmp.path().join("depth/000001.png"))
        .unwrap();
    let e = t.load_frame(1).unwrap_err().to_string();
    assert!(e.contains("frame 1") && e.contains("16-bit"), "{e}");
}

/// A lossless (float32 `.npy`) trajectory of 8 × 6 frames whose values are not on any 8- or 16-bit grid.
fn lossless_trajectory(dir: &Path) -> RgbdFrame {
    let (w, h) = (8, 6);
    let frame = RgbdFrame {
        width: w,
        height: h,
        rgb: (0..3 * w * h).map(|i| (i as f32 * 0.013).fract()).collect(),
        depth_m: (0..w * h).map(|i| 0.5 + i as f32 * 0.0371).collect(),
    };
    let intr = Intrinsics {
        width: w as u32,
        height: h as u32,
        fx: 4.0,
        fy: 4.0,
        cx: 4.0,
        cy: 3.0,
    };
    let mut writer = TrajectoryWriter::create(dir, intr, 1000.0)
        .unwrap()
        .lossless();
    writer.push(&frame, &Pose::identity()).unwrap();
    writer.finish().unwrap();
    frame
}

/// Writes a C-order `.npy` by hand (NumPy format 1.0): `descr` such as `<f4`, the shape, and raw data bytes.
fn write_npy(path: &Path, descr: &str, shape: &[usize], data: &[u8]) {
    let shape_text = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(data);
    std::fs::write(path, bytes).unwrap();
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Float32 `.npy` frames load back bit for bit (RGB `[H, W, 3]` ↔ `[3, H, W]`), and a hand-written NumPy
/// file means what NumPy means: row-major `[H, W, 3]`, NaN and ∞ depth as no reading.
#[test]
fn lossless_frames_round_trip_and_follow_numpy_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let frame = lossless_trajectory(tmp.path());
    assert!(tmp.path().join("rgb/000000.npy").is_file());
    let t = Trajectory::open(tmp.path()).unwrap();
    assert_eq!(t.load_frame(0).unwrap(), frame);

    // Pixel (row 1, column 2) red = 0.25, green = 0.5, blue = 0.75; depth NaN at (0, 0), +inf at (0, 1).
    let (w, h) = (8, 6);
    let mut hwc = vec![0f32; h * w * 3];
    hwc[(w + 2) * 3..(w + 2) * 3 + 3].copy_from_slice(&[0.25, 0.5, 0.75]);
    write_npy(
        &tmp.path().join("rgb/000000.npy"),
        "<f4",
        &[h, w, 3],
        &f32_bytes(&hwc),
    );
    let mut depth = vec![1.5f32; h * w];
    depth[0] = f32::NAN;
    depth[1] = f32::INFINITY;
    write_npy(
        &tmp.path().join("depth/000000.npy"),
        "<f4",
        &[h, w],
        &f32_bytes(&depth),
    );
    let f = t.load_frame(0).unwrap();
    let n = w * h;
    let px = w + 2;
    assert_eq!(
        [f.rgb[px], f.rgb[n + px], f.rgb[2 * n + px]],
        [0.25, 0.5, 0.75]
    );
    assert_eq!(f.rgb.iter().filter(|&&v| v != 0.0).count(), 3);
    assert_eq!(&f.depth_m[..3], &[0.0, 0.0, 1.5]);
    // Big-endian float32 reads the same.
    let be: Vec<u8> = depth.iter().flat_map(|v| v.to_be_bytes()).collect();
    write_npy(&tmp.path().join("depth/000000.npy"), ">f4", &[h, w], &be);
    assert_eq!(&t.load_frame(0).unwrap().depth_m[..3], &[0.0, 0.0, 1.5]);
}

/// Bad `.npy` frames are refused naming the frame, the file and what was expected; a header claiming a huge
/// array is refused from its shape, before the data is read.
#[test]
fn bad_npy_frames_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    lossless_trajectory(tmp.path());
    let t = Trajectory::open(tmp.path()).unwrap();
    let depth_path = tmp.path().join("depth/000000.npy");
    let err = |t: &Trajectory| t.load_frame(0).unwrap_err().to_string();

    write_npy(&depth_path, "<f4", &[8, 6], &f32_bytes(&[1.0; 48]));
    let e = err(&t);
    assert!(
        e.contains("frame 0")
            && e.contains("000000.npy")
            && e.contains("[8, 6]")
            && e.contains("[6, 8]"),
        "{e}"
    );
    write_npy(&depth_path, "<f8", &[6, 8], &[0u8; 8 * 48]);
    let e = err(&t);
    assert!(e.contains("float32") && e.contains("f8"), "{e}");
    let mut negative = vec![1.0f32; 48];
    negative[8 + 3] = -0.5;
    write_npy(&depth_path, "<f4", &[6, 8], &f32_bytes(&negative));
    let e = err(&t);
    assert!(e.contains("row 1, column 3") && e.contains("-0.5"), "{e}");
    // A header claiming 10^12 elements with no data behind it: refused from the shape, without allocating.
    write_npy(&depth_path, "<f4", &[1_000_000, 1_000_000], &[]);
    let e = err(&t);
    assert!(e.contains("[1000000, 1000000]"), "{e}");
    // Truncated data of the right shape.
    write_npy(&depth_path, "<f4", &[6, 8], &f32_bytes(&[1.0; 10]));
    let e = err(&t);
    assert!(e.contains("truncated") && e.contains("[6, 8]"), "{e}");
    std::fs::write(&depth_path, b"not numpy").unwrap();
    let e = err(&t);
    assert!(e.contains("not a NumPy .npy file"), "{e}");
    let mut rgb = vec![0.5f32; 6 * 8 * 3];
    rgb[5] = f32::NAN;
    write_npy(
        &tmp.path().join("rgb/000000.npy"),
        "<f4",
        &[6, 8, 3],
        &f32_bytes(&rgb),
    );
    let e = err(&t);
    assert!(
        e.contains("RGB value NaN at row 0, column 1, channel 2 is outside [0, 1]"),
        "{e}"
    );
    rgb[5] = 255.0;
    write_npy(
        &tmp.path().join("rgb/000000.npy"),
        "<f4",
        &[6, 8, 3],
        &f32_bytes(&rgb),
    );
    let e = err(&t);
    assert!(
        e.contains("RGB value 255 at row 0, column 1, channel 2"),
        "{e}"
    );
}

#[test]
fn bad_intrinsics_and_depth_scale() {
    let tmp = tempfile::tempdir().unwrap();
    valid_trajectory(tmp.path());
    edit_json(tmp.path(), |v| v["depth_scale"] = 0.0.into());
    assert!(open_err(tmp.path()).contains("depth_scale"));
    edit_json(tmp.path(), |v| {
        v["depth_scale"] = 1000.0.into();
        v["intrinsics"]["fx"] = (-1.0).into();
    });
    assert!(open_err(tmp.path()).contains("intrinsics"));
}

#[test]
fn truncated_and_wrong_shape_checkpoints() {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let ckpt = std::fs::read(shared.join("models/rnr/autoenc_large.ckpt")).unwrap();
    let truncated = tmp.path().join("truncated.ckpt");
    std::fs::write(&truncated, &ckpt[..ckpt.len() / 2]).unwrap();
    let e = RnrModel::load(&truncated)
        .err()
        .expect("truncated checkpoint must fail");
    assert!(
        matches!(e, Error::Weights { .. }) && e.to_string().contains("truncated.ckpt"),
        "{e}"
    );

    // A converted checkpoint with one tensor of the wrong shape.
    let good = tmp.path().join("good.safetensors");
    lernr::models::rnr::checkpoint::convert_to_safetensors(
        &shared.join("models/rnr/autoenc_large.ckpt"),
        &good,
    )
    .unwrap();
    assert!(RnrModel::load(&good).is_ok(), "converted weights load");
    let bytes = std::fs::read(&good).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.shape().to_vec(), v.data().to_vec()))
        .collect();
    for (n, shape, data) in owned.iter_mut() {
        if n == "encoder.conv_in.0.weight" {
            *shape = vec![64, 3, 3, 3];
            data.truncate(64 * 3 * 9 * 4);
        }
    }
    let views: Vec<_> = owned
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d)
                    .unwrap(),
            )
        })
        .collect();
    let bad = tmp.path().join("bad.safetensors");
    std::fs::write(&bad, safetensors::serialize(views, None).unwrap()).unwrap();
    let e = RnrModel::load(&bad)
        .err()
        .expect("wrong shape must fail")
        .to_string();
    assert!(
        e.contains("bad.safetensors") && e.contains("conv_in"),
        "{e}"
    );

    let e = RnrModel::load(tmp.path().join("absent.ckpt"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("absent.ckpt") && e.contains("not found"), "{e}");
}

fn tiny_map() -> LatentMap {
    let mut m = LatentMap::new(
        GridSpec::new(8, 0.25).unwrap(),
        32,
        Pose::identity(),
        HeightConfig::default(),
    )
    .unwrap();
    m.rnr[5] = 0.5;
    m.rnr_count[5] = 3;
    m.frame_poses.push(Pose::identity());
    m
}

#[test]
fn map_file_round_trip() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("m.safetensors");
    let mut m = tiny_map();
    m.heights.obstacle_top_m[9] = -0.65;
    m.heights.obstacle_bottom_m[9] = -1.05;
    save_map(&m, &p).unwrap();
    assert_eq!(load_map(&p).unwrap(), m);

    // A map written before lernr kept obstacle tops and bottoms (no `nav_obstacle_top`, `nav_obstacle_bottom`)
    // loads with none (−∞ everywhere: tops unknown, obstacles reaching down to the floor).
    let bytes = std::fs::read(&p).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let kept: Vec<(String, safetensors::tensor::TensorView)> = st
        .tensors()
        .into_iter()
        .filter(|(name, _)| name != "nav_obstacle_top" && name != "nav_obstacle_bottom")
        .collect();
    let old = safetensors::serialize(kept, meta.metadata().clone()).unwrap();
    let old_path = tmp.path().join("old.safetensors");
    std::fs::write(&old_path, old).unwrap();
    let loaded = load_map(&old_path).unwrap();
    assert!(loaded
        .heights
        .obstacle_top_m
        .iter()
        .all(|t| *t == f32::NEG_INFINITY));
    assert!(loaded
        .heights
        .obstacle_bottom_m
        .iter()
        .all(|t| *t == f32::NEG_INFINITY));
    assert_eq!(loaded.rnr, m.rnr);
}

#[test]
fn map_file_keeps_the_patch_weighting_and_reads_older_maps_as_uniform() {
    use lernr::map::{VlChannels, VlMode};
    use lernr::vl::{PatchWeighting, VlIdentity};
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("m.safetensors");
    let mut m = tiny_map();
    let dim = 4;
    m.vl = Some(VlChannels {
        weight_sum: Vec::new(),
        mode: VlMode::Dense,
        weighting: PatchWeighting::Confidence,
        identity: VlIdentity {
            backend: "test".into(),
            weights: "none".into(),
            sha256: "0".into(),
            dim,
            config_sha256: None,
            bridge: None,
        },
        data: (0..dim * 64).map(|i| i as f32 / 256.0).collect(),
        count: (0..64).map(|i| i % 3).collect(),
    });
    save_map(&m, &p).unwrap();
    assert_eq!(load_map(&p).unwrap(), m);

    // Maps written before the weighting was recorded have none in their metadata: uniform.
    let bytes = std::fs::read(&p).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    let text = meta["lernr"].replace(",\"weighting\":\"confidence\"", "");
    assert_ne!(text, meta["lernr"], "the metadata records the weighting");
    meta.insert("lernr".into(), text);
    let old_path = tmp.path().join("old.safetensors");
    std::fs::write(
        &old_path,
        safetensors::serialize(st.tensors(), Some(meta)).unwrap(),
    )
    .unwrap();
    let old = load_map(&old_path).unwrap();
    assert_eq!(old.vl.as_ref().unwrap().weighting, PatchWeighting::Uniform);
    assert_eq!(old.vl.unwrap().data, m.vl.unwrap().data);
}

#[test]
fn truncated_wrong_shape_and_wrong_version_maps() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("m.safetensors");
    save_map(&tiny_map(), &p).unwrap();
    let bytes = std::fs::read(&p).unwrap();

    let truncated = tmp.path().join("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() - 100]).unwrap();
    let e = load_map(&truncated).unwrap_err();
    assert!(
        matches!(e, Error::MapFile { .. }) && e.to_string().contains("truncated"),
        "{e}"
    );

    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    let rewrite =
        |name: &str, shape: Option<Vec<usize>>, meta: std::collections::HashMap<String, String>| {
            let owned: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = st
                .tensors()
                .into_iter()
                .map(|(n, v)| {
                    let mut s = v.shape().to_vec();
                    let mut d = v.data().to_vec();
                    if let (true, Some(ns)) = (n == "rnr", shape.clone()) {
                        d.truncate(ns.iter().product::<usize>() * 4);
                        s = ns;
                    }
                    (n, v.dtype(), s, d)
                })
                .collect();
            let views: Vec<_> = owned
                .iter()
                .map(|(n, t, s, d)| {
                    (
                        n.clone(),
                        safetensors::tensor::TensorView::new(*t, s.clone(), d).unwrap(),
                    )
                })
                .collect();
            let out = tmp.path().join(name);
            std::fs::write(&out, safetensors::serialize(views, Some(meta)).unwrap()).unwrap();
            out
        };
    let wrong_shape = rewrite("shape.safetensors", Some(vec![16, 8, 8]), meta.clone());
    let e = load_map(&wrong_shape).unwrap_err().to_string();
    assert!(e.contains("'rnr'") && e.contains("[32, 8, 8]"), "{e}");

    let mut old = meta.clone();
    let text = old["lernr"].replace("lernr-map/1", "lernr-map/0");
    old.insert("lernr".into(), text);
    let wrong_version = rewrite("version.safetensors", None, old);
    let e = load_map(&wrong_version).unwrap_err().to_string();
    assert!(
        e.contains("lernr-map/0") && e.contains("lernr-map/1"),
        "{e}"
    );

    let no_meta = rewrite("nometa.safetensors", None, Default::default());
    assert!(load_map(&no_meta)
        .unwrap_err()
        .to_string()
        .contains("not a lernr map"));
}
