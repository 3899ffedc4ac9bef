//! A `lernr build` killed (SIGKILL) at 16 random moments never leaves a broken map: the map file it was replacing
//! still loads with its old bytes (or, when the kill came after the rename, the new ones), and once a later build
//! succeeds no temporary file is left beside it. The moments are drawn from a seed printed by the test
//! (`LERNR_KILL_SEED` replays one).

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{shared_dir, Fixture};

/// xorshift64*: enough for spreading kill moments.
struct Moments(u64);
impl Moments {
    fn next_unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn build_command(traj: &Path, map: &Path, weights: &Path) -> std::process::Command {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_lernr"));
    cmd.args(["build", traj.to_str().unwrap(), "-o", map.to_str().unwrap()])
        .args(["--weights", weights.to_str().unwrap(), "--no-vl"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    cmd
}

fn temps_beside(map: &Path) -> Vec<String> {
    std::fs::read_dir(map.parent().unwrap())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect()
}

#[test]
fn a_killed_build_never_breaks_the_previous_map() {
    let Some(shared) = shared_dir() else { return };
    let fx = Fixture::load(&shared.join("fixtures/rnr/large.safetensors"));
    let weights = shared.join("models/rnr/autoenc_large.ckpt");
    let tmp = tempfile::tempdir().unwrap();
    let (old_traj, new_traj) = (tmp.path().join("old"), tmp.path().join("new"));
    common::write_fixture_trajectory(&fx, 128, 2, &old_traj, false);
    common::write_fixture_trajectory(&fx, 128, 4, &new_traj, false);
    let map = tmp.path().join("maps").join("map.lernr");
    std::fs::create_dir_all(map.parent().unwrap()).unwrap();

    // The map that the killed builds try to replace, and the one a completed rebuild writes.
    assert!(build_command(&old_traj, &map, &weights)
        .status()
        .unwrap()
        .success());
    let old_bytes = std::fs::read(&map).unwrap();
    let scratch = tmp.path().join("scratch.lernr");
    // The fastest of three rebuilds: kill moments are fractions of it, and one slow run (a cold cache, a busy
    // host) would put most of them after the build has already finished.
    let rebuild = (0..3)
        .map(|_| {
            let started = Instant::now();
            assert!(build_command(&new_traj, &scratch, &weights)
                .status()
                .unwrap()
                .success());
            started.elapsed()
        })
        .min()
        .expect("three timings");
    let new_bytes = std::fs::read(&scratch).unwrap();
    assert_ne!(old_bytes, new_bytes);

    let seed = std::env::var("LERNR_KILL_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos() as u64
                | 1
        });
    eprintln!("kill moments from LERNR_KILL_SEED={seed}; one build takes {rebuild:?}");
    let mut moments = Moments(seed);
    let (mut killed, mut finished, mut torn_temps) = (0, 0, 0);
    for k in 0..16 {
        // Half the moments anywhere in the build, half in its last quarter and just past it, where it writes.
        let u = moments.next_unit();
        let at = if k % 2 == 0 { 1.1 * u } else { 0.75 + 0.35 * u };
        let at = rebuild.mul_f64(at);
        let mut child = build_command(&new_traj, &map, &weights).spawn().unwrap();
        std::thread::sleep(at);
        let status = match child.try_wait().unwrap() {
            Some(status) => status,
            None => {
                child.kill().unwrap();
                child.wait().unwrap()
            }
        };
        let bytes = std::fs::read(&map).unwrap();
        if status.success() {
            finished += 1;
            assert_eq!(bytes, new_bytes, "a completed build wrote another map");
            // Put the old map back for the next kill.
            std::fs::write(&map, &old_bytes).unwrap();
        } else {
            killed += 1;
            assert!(
                bytes == old_bytes || bytes == new_bytes,
                "killed after {at:?}: the map holds neither the old nor the new bytes"
            );
            lernr::load_map(&map).expect("the map still loads after a kill");
            torn_temps += temps_beside(&map).len();
            if bytes == new_bytes {
                std::fs::write(&map, &old_bytes).unwrap();
            }
        }
    }
    eprintln!(
        "{killed} builds killed ({torn_temps} temporary files seen after them), {finished} finished before their kill"
    );
    assert!(killed >= 6, "most builds must be killed to test anything");

    // A build that runs to the end clears what the killed ones left.
    let deadline = Instant::now() + Duration::from_secs(600);
    assert!(build_command(&new_traj, &map, &weights)
        .status()
        .unwrap()
        .success());
    assert!(Instant::now() < deadline);
    assert_eq!(std::fs::read(&map).unwrap(), new_bytes);
    assert_eq!(
        temps_beside(&map),
        Vec::<String>::new(),
        "temporary files left"
    );
}
