//! Replica, ScanNet and frame-selection tests (TUM and association are in `tests.rs`).

use std::fs;
use std::path::PathBuf;

use super::tests::{err_text, write_depth, write_rgb};
use super::*;

/// A Replica scene with `n` frames on disk (6 × 4) and `traj` as traj.txt.
fn replica_folder(n: usize, traj: &str) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("office0");
    for i in 0..n {
        write_rgb(&src.join(format!("results/frame{i:06}.jpg")), 6, 4);
        write_depth(&src.join(format!("results/depth{i:06}.png")), 6, 4, 6553);
    }
    fs::write(src.join("traj.txt"), traj).unwrap();
    (tmp, src)
}

const TRAJ_ID: &str = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1";

#[test]
fn replica_reads_traj_and_cam_params() {
    let traj =
        format!("{TRAJ_ID}\n1.0 0.0 0.0 0.5 0.0 1.0 0.0 -1.0 0.0 0.0 1.0 2.0 0.0 0.0 0.0 1.0\n\n");
    let (tmp, src) = replica_folder(3, &traj);
    let text = err_text(read_recording(
        DatasetFormat::Replica,
        &src,
        &ReadOptions::default(),
    ));
    assert!(
        text.contains("--intrinsics") && text.contains("cam_params.json"),
        "{text}"
    );

    let params = r#"{"camera": {"w": 6, "h": 4, "fx": 3.0, "fy": 3.5, "cx": 2.5, "cy": 1.5, "scale": 6553.0}}"#;
    fs::write(tmp.path().join("cam_params.json"), params).unwrap();
    let (traj, report) =
        read_recording(DatasetFormat::Replica, &src, &ReadOptions::default()).unwrap();
    assert_eq!((report.listed, report.read), (2, 2));
    assert!(report.intrinsics_source.ends_with("cam_params.json"));
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("1 colour frames beyond")),
        "{:?}",
        report.warnings
    );
    assert_eq!(traj.intrinsics, intrinsics_of((6, 4), [3.0, 3.5, 2.5, 1.5]));
    assert_eq!(traj.depth_scale, 6553.0);
    assert_eq!(traj.frames[1].timestamp_s, None);
    let p = traj.frames[1].camera_to_world;
    assert_eq!((p[(0, 3)], p[(1, 3)], p[(2, 3)]), (0.5, -1.0, 2.0));
    assert_eq!((p[(1, 1)], p[(2, 2)]), (-1.0, -1.0));
    assert!((traj.load_frame(0).unwrap().depth_m[0] - 1.0).abs() < 1e-6);

    let opts = ReadOptions {
        intrinsics: Some([5.0, 5.0, 3.0, 2.0]),
        ..ReadOptions::default()
    };
    let (traj, report) = read_recording(DatasetFormat::Replica, &src, &opts).unwrap();
    assert_eq!(
        (
            report.intrinsics_source.as_str(),
            traj.intrinsics.fx,
            traj.depth_scale
        ),
        ("--intrinsics", 5.0, 6553.0),
        "--intrinsics overrides the camera, cam_params.json still gives the depth scale"
    );
}

#[test]
fn replica_errors_name_file_and_line() {
    let (_tmp, src) = replica_folder(2, &format!("{TRAJ_ID}\n1 2 3\n"));
    let opts = ReadOptions {
        intrinsics: Some([5.0, 5.0, 3.0, 2.0]),
        ..ReadOptions::default()
    };
    let text = err_text(read_recording(DatasetFormat::Replica, &src, &opts));
    assert!(
        text.contains("traj.txt:2: expected 16 numbers") && text.contains("'1 2 3'"),
        "{text}"
    );

    let (_tmp, src) = replica_folder(2, &format!("{TRAJ_ID}\n2 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n"));
    let text = err_text(read_recording(DatasetFormat::Replica, &src, &opts));
    assert!(
        text.contains("traj.txt:2: expected a rigid camera_to_world"),
        "{text}"
    );

    let (_tmp, src) = replica_folder(1, &format!("{TRAJ_ID}\n{TRAJ_ID}\n"));
    let text = err_text(read_recording(DatasetFormat::Replica, &src, &opts));
    assert!(
        text.contains("frame000001.jpg: missing: traj.txt line 2"),
        "{text}"
    );
}

#[test]
fn every_and_max_frames_are_counted() {
    let traj: String = (0..10).map(|_| format!("{TRAJ_ID}\n")).collect();
    let (_tmp, src) = replica_folder(10, &traj);
    let opts = ReadOptions {
        every: 3,
        max_frames: Some(3),
        max_depth_m: Some(4.0),
        intrinsics: Some([5.0, 5.0, 3.0, 2.0]),
        tum_camera: None,
    };
    let (traj, report) = read_recording(DatasetFormat::Replica, &src, &opts).unwrap();
    let names: Vec<_> = traj
        .frames
        .iter()
        .map(|f| f.rgb_path.file_name().unwrap().to_owned())
        .collect();
    assert_eq!(
        names,
        ["frame000000.jpg", "frame000003.jpg", "frame000006.jpg"]
    );
    assert_eq!(
        report.skipped,
        vec![
            ("--every 3".to_string(), 6),
            ("--max-frames".to_string(), 1)
        ]
    );
    assert_eq!(
        (report.listed, report.read, traj.max_depth_m),
        (10, 3, Some(4.0))
    );
    let bad = ReadOptions { every: 0, ..opts };
    let err = read_recording(DatasetFormat::Replica, &src, &bad).unwrap_err();
    assert!(matches!(err, Error::Config(_)), "{err}");
}

/// A ScanNet scene: colour 16 × 12, depth 8 × 6, frames `numbers`; pose `-inf` for `lost`, no depth for
/// `no_depth`.
fn scannet_folder(numbers: &[u32], lost: u32, no_depth: u32) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("scene0000_00");
    for &n in numbers {
        write_rgb(&src.join(format!("color/{n}.jpg")), 16, 12);
        if n != no_depth {
            write_depth(&src.join(format!("depth/{n}.png")), 8, 6, 1000);
        }
        let pose = if n == lost {
            "-inf -inf -inf -inf\n-inf -inf -inf -inf\n-inf -inf -inf -inf\n-inf -inf -inf -inf\n"
                .to_string()
        } else {
            format!("1 0 0 {n}\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
        };
        fs::create_dir_all(src.join("pose")).unwrap();
        fs::write(src.join(format!("pose/{n}.txt")), pose).unwrap();
    }
    fs::create_dir_all(src.join("intrinsic")).unwrap();
    fs::write(
        src.join("intrinsic/intrinsic_color.txt"),
        "20 0 8 0\n0 18 6 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    (tmp, src)
}

#[test]
fn scannet_orders_numerically_skips_lost_tracking_and_scales_colour_intrinsics() {
    let (_tmp, src) = scannet_folder(&[0, 1, 2, 9, 10], 2, 1);
    let (traj, report) =
        read_recording(DatasetFormat::Scannet, &src, &ReadOptions::default()).unwrap();
    let names: Vec<_> = traj
        .frames
        .iter()
        .map(|f| f.rgb_path.file_name().unwrap().to_owned())
        .collect();
    assert_eq!(names, ["0.jpg", "9.jpg", "10.jpg"]);
    assert_eq!(traj.frames[2].camera_to_world[(0, 3)], 10.0);
    assert_eq!(
        report.skipped,
        vec![
            ("no depth image".to_string(), 1),
            ("pose has non-finite entries".to_string(), 1)
        ]
    );
    assert_eq!(
        traj.rgb_size,
        Some(ImageSize {
            width: 16,
            height: 12
        })
    );
    assert_eq!(
        traj.intrinsics,
        intrinsics_of((8, 6), [10.0, 9.0, 4.0, 3.0])
    );
    assert_eq!(
        report.intrinsics_source,
        "intrinsic/intrinsic_color.txt scaled from 16x12 to 8x6"
    );
    assert_eq!(traj.depth_scale, 1000.0);
    let frame = traj.load_frame(1).unwrap();
    assert_eq!((frame.width, frame.height), (8, 6));

    fs::write(
        src.join("intrinsic/intrinsic_depth.txt"),
        "7 0 3.5 0\n0 7.5 2.5 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    fs::remove_file(src.join("pose/9.txt")).unwrap();
    let (traj, report) =
        read_recording(DatasetFormat::Scannet, &src, &ReadOptions::default()).unwrap();
    assert_eq!(traj.intrinsics, intrinsics_of((8, 6), [7.0, 7.5, 3.5, 2.5]));
    assert_eq!(report.intrinsics_source, "intrinsic/intrinsic_depth.txt");
    assert!(report.skipped.contains(&("no pose file".to_string(), 1)));

    fs::write(
        src.join("pose/10.txt"),
        "1 0 0 0\n0 1 0 0\n0 0 1\n0 0 0 1\n",
    )
    .unwrap();
    let text = err_text(read_recording(
        DatasetFormat::Scannet,
        &src,
        &ReadOptions::default(),
    ));
    assert!(text.contains("pose/10.txt:3: expected 4 numbers"), "{text}");
}

#[test]
fn formats_and_cameras_parse() {
    assert_eq!("TUM".parse::<DatasetFormat>(), Ok(DatasetFormat::Tum));
    assert_eq!(DatasetFormat::Scannet.to_string(), "scannet");
    let e = "kitti".parse::<DatasetFormat>().unwrap_err();
    assert!(e.contains("tum, replica or scannet"), "{e}");
    assert_eq!("freiburg2".parse::<TumCamera>(), Ok(TumCamera::Fr2));
    assert_eq!("fr1".parse::<TumCamera>(), Ok(TumCamera::Fr1));
    assert!("fr4"
        .parse::<TumCamera>()
        .unwrap_err()
        .contains("fr1, fr2, fr3"));
    assert_eq!(TumCamera::Fr2.intrinsics(), (520.9, 521.0, 325.1, 249.7));
}
