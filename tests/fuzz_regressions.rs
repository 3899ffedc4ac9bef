//! Every input the fuzzers found a bug with (minimised, `tests/fuzz_regressions/<target>/`), replayed through
//! the same entry point as the fuzz target: each must now return without a panic. See docs/fuzzing.md.

use std::path::Path;

#[test]
fn every_fuzz_finding_stays_fixed() {
    // Third-party panics lernr turns into errors stay quiet, as in the binary and the fuzz targets.
    lernr::core::panic_guard::install_quiet_hook();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions");
    let mut replayed = 0;
    for (name, target) in lernr::tasks::fuzz::TARGETS {
        let dir = root.join(name);
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        let mut files: Vec<_> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        files.sort();
        for file in files.iter().filter(|f| f.is_file()) {
            let bytes = std::fs::read(file).expect("regression input readable");
            let started = std::time::Instant::now();
            target(&bytes);
            assert!(
                started.elapsed().as_secs_f64() < 5.0,
                "{} took {:?} (a hang the fuzzer found must stay fixed)",
                file.display(),
                started.elapsed()
            );
            replayed += 1;
        }
    }
    for entry in std::fs::read_dir(&root).expect("tests/fuzz_regressions exists") {
        let path = entry.expect("readable").path();
        let name = path
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        assert!(
            !path.is_dir() || lernr::tasks::fuzz::TARGETS.iter().any(|(t, _)| *t == name),
            "tests/fuzz_regressions/{name} names no fuzz target"
        );
    }
    eprintln!("replayed {replayed} fuzz findings");
}
