//! The furniture libraries beyond Sweet Home 3D's (scripts/fetch-furniture.sh; CI fetches them and fails
//! without them) and the procedural pieces: each loader on the real files of its library (sizes, placement
//! on the floor, textures found), damaged files refused with errors naming them, and the evaluation
//! apartments unchanged by any of it (byte for byte).

mod common;

use std::path::Path;

use lernr::sim::catalog::{AssetLibrary, FurnitureEntry, ModelFormat};
use lernr::sim::classes::{ObjectClass, Split, Vocabulary};
use lernr::sim::mesh::{load_furniture_mesh, TextureCache};
use lernr::sim::scene::{prepare, write_simulation, SimConfig};
use lernr::sim::sources::{ExtraLibrary, FurnitureSources};

fn all_sources(procedural: usize) -> FurnitureSources {
    FurnitureSources {
        libraries: ExtraLibrary::ALL.to_vec(),
        procedural_per_class: procedural,
    }
}

/// Loads every entry's mesh and checks it is fitted to the entry's size with its bottom on the floor.
fn check_meshes(entries: &[&FurnitureEntry]) -> Vec<lernr::sim::mesh::Mesh> {
    let mut textures = TextureCache::default();
    entries
        .iter()
        .map(|e| {
            let mesh = load_furniture_mesh(e, &mut textures)
                .unwrap_or_else(|err| panic!("{}: {err}", e.id));
            let (lo, hi) = mesh.bounds();
            let want = [e.width_cm, e.height_cm, e.depth_cm];
            for k in 0..3 {
                let got = (hi[k] - lo[k]) as f64 * 100.0;
                assert!(
                    (got - want[k]).abs() < 0.5,
                    "{}: axis {k} is {got:.1} cm, entry says {:.1}",
                    e.id,
                    want[k]
                );
            }
            assert!(lo[1].abs() < 1e-4, "{}: bottom at {} m", e.id, lo[1]);
            assert!(
                ((lo[0] + hi[0]) / 2.0).abs() < 1e-3 && ((lo[2] + hi[2]) / 2.0).abs() < 1e-3,
                "{}",
                e.id
            );
            mesh
        })
        .collect()
}

/// A plausible height for a class, centimetres.
fn height_range(class: ObjectClass) -> std::ops::RangeInclusive<f64> {
    use ObjectClass::*;
    match class {
        Cup => 5.0..=20.0,
        Lamp => 30.0..=260.0,
        Refrigerator | Wardrobe => 120.0..=240.0,
        Bookshelf => 80.0..=230.0,
        Tv => 40.0..=120.0,
        _ => 30.0..=150.0,
    }
}

#[test]
fn every_library_loads_on_its_real_files_sized_on_the_floor_and_textured() {
    let Some(dir) = common::real_extra_assets_dir() else {
        return;
    };
    let library = AssetLibrary::open_with(&dir, &all_sources(0)).unwrap();
    for extra in ExtraLibrary::ALL {
        let entries: Vec<&FurnitureEntry> = library
            .extra
            .iter()
            .filter(|e| e.library == extra.name())
            .collect();
        assert!(
            entries.len() >= 12,
            "{}: {} pieces",
            extra.name(),
            entries.len()
        );
        for e in &entries {
            let class = e.class.unwrap_or_else(|| panic!("{}: no class", e.id));
            assert!(
                height_range(class).contains(&e.height_cm),
                "{} ({class:?}): {} cm tall",
                e.id,
                e.height_cm
            );
            assert!(!e.creator.is_empty() && !e.license.is_empty(), "{}", e.id);
        }
        let meshes = check_meshes(&entries);
        // Colours or textures found: no piece is all the fallback grey.
        for (e, m) in entries.iter().zip(&meshes) {
            let grey = lernr::sim::mesh::Material::colour([0.75, 0.75, 0.75]).diffuse;
            assert!(
                m.materials
                    .iter()
                    .any(|mat| mat.texture.is_some() || mat.diffuse != grey),
                "{}",
                e.id
            );
        }
        let textured = meshes
            .iter()
            .filter(|m| m.materials.iter().any(|mat| mat.texture.is_some()))
            .count();
        match extra {
            // Almond pieces have one base colour and no texture.
            ExtraLibrary::Almond => assert_eq!(textured, 0),
            ExtraLibrary::Homedecor | ExtraLibrary::Ufoai => {
                assert!(
                    textured * 10 >= meshes.len() * 9,
                    "{}: {textured} of {} textured",
                    extra.name(),
                    meshes.len()
                )
            }
        }
    }
    // Almond's sizes are its contracts' (mm → cm): the toilet is 448.4 × 800 × 670.3 mm.
    let toilet = library
        .extra
        .iter()
        .find(|e| e.id == "almond#gen-toilet-1")
        .unwrap();
    for (got, want) in [toilet.width_cm, toilet.height_cm, toilet.depth_cm]
        .into_iter()
        .zip([44.84, 80.0, 67.03])
    {
        assert!((got - want).abs() < 1e-9, "{got} cm, contract {want} cm");
    }
    // Home Decor: a wall-mounted sofa stands up (wider than tall), its registration's texture found.
    let sofa = library
        .extra
        .iter()
        .find(|e| e.id.starts_with("homedecor#lrfurn_sofa_long"))
        .unwrap();
    assert!(sofa.width_cm > 2.0 * sofa.height_cm, "{sofa:?}");
    let ModelFormat::Minetest { tiles, wallmounted } = &sofa.format else {
        panic!()
    };
    assert!(*wallmounted);
    assert!(tiles[0]
        .texture
        .as_ref()
        .unwrap()
        .ends_with("lrfurn_upholstery.png"));
}

#[test]
fn the_class_table_counts_every_source_and_extras_are_training_only() {
    let Some(dir) = common::real_extra_assets_dir() else {
        return;
    };
    let plain = AssetLibrary::open(&dir).unwrap();
    let library = AssetLibrary::open_with(&dir, &all_sources(3)).unwrap();
    let before = Vocabulary::new(&plain.furniture);
    let vocab = Vocabulary::of_library(&library);
    // Sweet Home 3D's models keep their indices and splits; the extras come after, all in the train split.
    assert_eq!(
        vocab.models.len(),
        before.models.len() + library.extra.len()
    );
    for (a, b) in before.models.iter().zip(&vocab.models) {
        assert_eq!(
            (a.entry.id.as_str(), a.split, a.class),
            (b.entry.id.as_str(), b.split, b.class)
        );
    }
    assert!(vocab.models[before.models.len()..]
        .iter()
        .all(|m| m.split == Split::Train));
    assert_eq!(
        library
            .extra
            .iter()
            .filter(|e| e.library == "procedural")
            .count(),
        3 * ObjectClass::ALL.len()
    );
    // `lernr classes` lists them per library.
    let out = common::lernr(&[
        "classes",
        "--furniture",
        "almond,homedecor,ufoai",
        "--procedural",
        "3",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    for name in ["almond", "homedecor", "ufoai", "procedural", "Scopia"] {
        assert!(text.contains(name), "{name} missing from:\n{text}");
    }
}

/// Every file under a folder, by relative path.
fn folder_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let name = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.push((name, std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

#[test]
fn evaluation_apartments_are_byte_identical_whatever_training_furniture_is_added() {
    let Some(dir) = common::real_extra_assets_dir() else {
        return;
    };
    let plain = AssetLibrary::open(&dir).unwrap();
    let extended = AssetLibrary::open_with(&dir, &all_sources(4)).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    for seed in [7000u64, 8003] {
        let mut config = SimConfig {
            seed,
            split: Split::Eval,
            ..SimConfig::default()
        };
        config.walk.frames = 12;
        let a = tmp.path().join(format!("plain{seed}"));
        let b = tmp.path().join(format!("extended{seed}"));
        write_simulation(&prepare(&plain, &config).unwrap(), &a, &|_| {}).unwrap();
        write_simulation(&prepare(&extended, &config).unwrap(), &b, &|_| {}).unwrap();
        let (fa, fb) = (folder_bytes(&a), folder_bytes(&b));
        assert!(fa.len() > 12);
        assert_eq!(fa.len(), fb.len());
        for ((na, ba), (nb, bb)) in fa.iter().zip(&fb) {
            assert_eq!(na, nb);
            assert!(
                ba == bb,
                "seed {seed}: {na} differs with the extra furniture"
            );
        }
    }
    // Training apartments do use them.
    let mut config = SimConfig {
        seed: 1000,
        ..SimConfig::default()
    };
    config.walk.frames = 1;
    let sim = prepare(&extended, &config).unwrap();
    let vocab = Vocabulary::of_library(&extended);
    let sh3d = Vocabulary::new(&extended.furniture).models.len();
    assert!(
        sim.layout.objects.iter().any(|o| o.model >= sh3d),
        "{}",
        vocab.models.len()
    );
}

/// A copy of one library's folder in a scratch directory, so its files can be damaged.
fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let target = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &target);
        } else {
            std::fs::copy(&p, &target).unwrap();
        }
    }
}

#[test]
fn damaged_library_files_are_refused_with_errors_naming_them() {
    let Some(dir) = common::real_extra_assets_dir() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    for extra in ExtraLibrary::ALL {
        copy_tree(&extra.dir(&dir), &extra.dir(root));
    }
    // The scratch root needs Sweet Home 3D's catalogue too (the procedural textures come from it).
    std::os::unix::fs::symlink(dir.join("furniture"), root.join("furniture")).unwrap();
    std::os::unix::fs::symlink(dir.join("sweethome3d"), root.join("sweethome3d")).unwrap();
    let sources = all_sources(0);
    let library = AssetLibrary::open_with(root, &sources).unwrap();
    let mut textures = TextureCache::default();

    // A truncated GLB: an error naming the file, at load.
    let glb = library
        .extra
        .iter()
        .find(|e| e.library == "almond")
        .unwrap();
    let bytes = std::fs::read(&glb.model_path).unwrap();
    for cut in [0, 11, 20, bytes.len() / 2] {
        std::fs::write(&glb.model_path, &bytes[..cut]).unwrap();
        let err = load_furniture_mesh(glb, &mut textures)
            .unwrap_err()
            .to_string();
        assert!(err.contains(&glb.model_path.display().to_string()), "{err}");
    }
    std::fs::write(&glb.model_path, &bytes).unwrap();
    // A truncated MD2.
    let md2 = library.extra.iter().find(|e| e.library == "ufoai").unwrap();
    let bytes = std::fs::read(&md2.model_path).unwrap();
    for cut in [0, 40, 68, bytes.len() / 2, bytes.len() - 3] {
        std::fs::write(&md2.model_path, &bytes[..cut]).unwrap();
        let err = load_furniture_mesh(md2, &mut textures)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("MD2") && err.contains(&md2.model_path.display().to_string()),
            "{err}"
        );
        // The library reads every MD2 when it opens, so the damage shows there too.
        let err = AssetLibrary::open_with(root, &sources)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("MD2") && err.contains(&md2.model_path.display().to_string()),
            "{err}"
        );
    }
    std::fs::write(&md2.model_path, &bytes).unwrap();
    // A Home Decor texture gone: the documented fallback colour, not an error.
    let sofa = library
        .extra
        .iter()
        .find(|e| e.id.starts_with("homedecor#lrfurn_sofa_long"))
        .unwrap()
        .clone();
    let ModelFormat::Minetest { tiles, .. } = &sofa.format else {
        panic!()
    };
    std::fs::remove_file(tiles[0].texture.as_ref().unwrap()).unwrap();
    let again = AssetLibrary::open_with(root, &sources).unwrap();
    let sofa = again.extra.iter().find(|e| e.id == sofa.id).unwrap();
    let ModelFormat::Minetest { tiles, .. } = &sofa.format else {
        panic!()
    };
    assert!(tiles[0].texture.is_none());
    load_furniture_mesh(sofa, &mut TextureCache::default()).unwrap();
    // A truncated Home Decor OBJ and a damaged Almond contract: errors naming the file when the library is read.
    let obj = sofa.model_path.clone();
    std::fs::write(&obj, b"v 0 0 0\nv 1 0 0\nf 1 2 9\n").unwrap();
    let err = AssetLibrary::open_with(root, &sources)
        .unwrap_err()
        .to_string();
    assert!(err.contains("lrfurn_sofa_long.obj"), "{err}");
    std::fs::remove_file(&obj).unwrap();
    let err = AssetLibrary::open_with(root, &sources)
        .unwrap_err()
        .to_string();
    assert!(err.contains("lrfurn_sofa_long.obj"), "{err}");
    let only_almond = FurnitureSources {
        libraries: vec![ExtraLibrary::Almond],
        procedural_per_class: 0,
    };
    let contract = ExtraLibrary::Almond
        .dir(root)
        .join("models/gen-toilet-1.almond.json");
    std::fs::write(&contract, b"{\"asset_id\": \"gen-toilet-1\", \"name\": ").unwrap();
    let err = AssetLibrary::open_with(root, &only_almond)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("gen-toilet-1.almond.json") && err.contains("contract"),
        "{err}"
    );
    // A library that was not fetched names the script.
    std::fs::remove_dir_all(ExtraLibrary::Ufoai.dir(root)).unwrap();
    let only_ufoai = FurnitureSources {
        libraries: vec![ExtraLibrary::Ufoai],
        procedural_per_class: 0,
    };
    let err = AssetLibrary::open_with(root, &only_ufoai)
        .unwrap_err()
        .to_string();
    assert!(err.contains("fetch-furniture.sh"), "{err}");
}
