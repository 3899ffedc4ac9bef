//! The layering rule of `scripts/check-layers.py` (run by CI): it passes on lernr's own `src/`, and it fails,
//! naming the file, line and import, on a tree that imports upward or has folders importing each other.

use std::path::Path;
use std::process::Command;

fn check(root: &Path) -> (bool, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check-layers.py");
    let out = Command::new("python3")
        .arg(&script)
        .current_dir(root)
        .output()
        .expect("python3 runs (CI has it)");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

fn write(root: &Path, file: &str, text: &str) {
    let path = root.join("src").join(file);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

#[test]
fn lernr_itself_keeps_its_layers() {
    let (ok, out) = check(Path::new(env!("CARGO_MANIFEST_DIR")));
    assert!(ok, "{out}");
    assert!(out.contains("layers ok"), "{out}");
}

#[test]
fn an_upward_import_is_named_with_its_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "lib.rs", "pub mod core;\npub mod map;\n");
    write(dir.path(), "core/mod.rs", "pub mod draw;\n");
    write(
        dir.path(),
        "core/draw.rs",
        "//! Drawing.\n\n// crate::map::LatentMap in a comment is no import\nuse crate::map::LatentMap;\n",
    );
    write(
        dir.path(),
        "map/mod.rs",
        "use crate::core::draw;\npub struct LatentMap;\n",
    );
    let (ok, out) = check(dir.path());
    assert!(!ok, "an import from core to map must fail:\n{out}");
    assert!(
        out.contains("src/core/draw.rs:4: imports `crate::map::LatentMap` ('map', a layer above) from layer 'core'"),
        "{out}"
    );
    assert!(
        !out.contains("draw.rs:3"),
        "comments are not imports:\n{out}"
    );
}

#[test]
fn folders_of_one_layer_may_not_import_each_other() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "lib.rs", "pub mod map;\npub mod sim;\n");
    write(
        dir.path(),
        "map/mod.rs",
        "use crate::sim::Scene;\npub struct LatentMap;\n",
    );
    write(dir.path(), "sim/mod.rs", "pub struct Scene;\n");
    let (ok, out) = check(dir.path());
    assert!(!ok, "{out}");
    assert!(
        out.contains("src/map/mod.rs:1: imports `crate::sim::Scene` ('sim', the same layer)"),
        "{out}"
    );
}

#[test]
fn a_ring_between_sub_folders_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "lib.rs", "pub mod models;\n");
    write(dir.path(), "models/mod.rs", "pub mod rnr;\npub mod clip;\n");
    write(
        dir.path(),
        "models/rnr/mod.rs",
        "use crate::models::clip::Tokenizer;\npub struct Rnr;\n",
    );
    write(
        dir.path(),
        "models/clip/mod.rs",
        "use super::rnr::Rnr;\npub struct Tokenizer;\n",
    );
    let (ok, out) = check(dir.path());
    assert!(!ok, "{out}");
    assert!(out.contains("import ring between folders"), "{out}");
    assert!(out.contains("models/rnr/ -> models/clip/"), "{out}");
    assert!(out.contains("models/clip/ -> models/rnr/"), "{out}");
}

#[test]
fn grouped_and_nested_imports_are_read_item_by_item() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "lib.rs",
        "pub mod core;\npub mod map;\npub mod models;\n",
    );
    // A group straight after `crate::`, over several lines: its `map` item reaches upward.
    write(
        dir.path(),
        "core/mod.rs",
        "use crate::{\n    map::LatentMap,\n    Error,\n};\n",
    );
    write(dir.path(), "map/mod.rs", "pub struct LatentMap;\n");
    // A nested group: `clip` comes after an inner group and still counts (a ring with clip's import of rnr).
    write(dir.path(), "models/mod.rs", "pub mod rnr;\npub mod clip;\n");
    write(
        dir.path(),
        "models/rnr/mod.rs",
        "use crate::models::{rnr::{Own}, clip::{Tok}};\npub struct Rnr;\npub struct Own;\n",
    );
    write(
        dir.path(),
        "models/clip/mod.rs",
        "use super::{rnr::Rnr};\npub struct Tok;\n",
    );
    let (ok, out) = check(dir.path());
    assert!(!ok, "{out}");
    assert!(
        out.contains("src/core/mod.rs:1: imports `crate::map::LatentMap` ('map', a layer above)"),
        "{out}"
    );
    assert!(out.contains("models/rnr/ -> models/clip/"), "{out}");
    assert!(out.contains("models/clip/ -> models/rnr/"), "{out}");
}
