//! The binary's start-up check of the CPU against the features it was compiled for (`src/main.rs`), run under
//! `qemu-x86_64` (Debian's qemu-user; skipped without it) as CPUs below and at lernr's x86-64-v3 floor.

use std::process::Command;

fn qemu() -> Option<&'static str> {
    let found = Command::new("qemu-x86_64").arg("--version").output().ok()?;
    found.status.success().then_some("qemu-x86_64")
}

#[test]
fn a_cpu_below_the_floor_is_told_why_and_one_at_it_runs() {
    if !cfg!(all(target_arch = "x86_64", target_os = "linux")) || !cfg!(target_feature = "avx2") {
        return; // a build below the floor has nothing to refuse
    }
    let Some(qemu) = qemu() else {
        eprintln!("skipping: no qemu-x86_64 (apt-get install qemu-user)");
        return;
    };
    let exe = env!("CARGO_BIN_EXE_lernr");
    // Nehalem (2008): SSE4.2, no AVX.
    let old = Command::new(qemu)
        .args(["-cpu", "Nehalem", exe, "--version"])
        .output()
        .expect("run qemu");
    let err = String::from_utf8_lossy(&old.stderr);
    assert_eq!(old.status.code(), Some(3), "stderr: {err}");
    assert!(
        err.contains("compiled for CPU features this CPU lacks:")
            && err.contains(" avx2")
            && err.contains("RUSTFLAGS"),
        "{err}"
    );
    // Haswell (2013): the floor itself.
    let ok = Command::new(qemu)
        .args(["-cpu", "Haswell", exe, "--version"])
        .output()
        .expect("run qemu");
    assert!(
        ok.status.success() && String::from_utf8_lossy(&ok.stdout).starts_with("lernr "),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
}
