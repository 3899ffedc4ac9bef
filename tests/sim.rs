//! Simulator: catalogue reading, model loading rules, splits, layouts, renderer geometry, ground-truth
//! consistency and determinism, on a tiny asset folder the tests write themselves.

mod common;

use std::path::Path;

use lernr::core::geometry::pose::yaw_pose;
use lernr::core::geometry::Intrinsics;
use lernr::core::trajectory::{load_instance_png, Trajectory};
use lernr::sim::catalog::{AssetLibrary, FurnitureEntry};
use lernr::sim::classes::{classify, misfit, ObjectClass, Split, Vocabulary};
use lernr::sim::layout::{LayoutOptions, RoomKind, FURNITURE_GAP_M};
use lernr::sim::mesh::{load_furniture_mesh, Material, Mesh, TextureCache};
use lernr::sim::raster::{render, Instance, World, ID_CEILING, ID_FLOOR, ID_NONE, ID_WALL};
use lernr::sim::scene::{prepare, write_simulation, SimConfig};
use lernr::sim::walkable::WalkableGrid;

fn tiny_library() -> (tempfile::TempDir, AssetLibrary) {
    let dir = tempfile::tempdir().unwrap();
    common::tiny_assets::write_tiny_assets(dir.path());
    let library = AssetLibrary::open(dir.path()).unwrap();
    (dir, library)
}

fn config(seed: u64, split: Split, frames: usize) -> SimConfig {
    let mut c = SimConfig {
        seed,
        split,
        ..SimConfig::default()
    };
    c.walk.frames = frames;
    c
}

#[test]
fn catalogue_entries_classes_and_splits() {
    let (_dir, library) = tiny_library();
    assert_eq!(library.furniture.len(), 47);
    assert_eq!(library.textures.len(), 3);
    let first = &library.furniture[0];
    assert_eq!(first.id, "Tiny#m1");
    assert_eq!(
        first.tags,
        vec!["Caf\u{e9}".to_string(), "Seat".to_string()],
        "ISO-8859-1 decoding"
    );
    assert_eq!(
        first.license, "CC0 test models",
        "library licence is inherited"
    );
    assert_eq!(first.creator, "Tester 1");
    assert!(
        library
            .furniture
            .iter()
            .filter(|e| e.model_rotation.is_some())
            .count()
            >= 5
    );
    // Outdoor, vehicle and door entries are not placed.
    let unplaced: Vec<&str> = library
        .furniture
        .iter()
        .filter(|e| classify(e).is_none())
        .map(|e| e.name.as_str())
        .collect();
    assert_eq!(unplaced, vec!["Chair", "Car", "Door"]);
    let vocab = Vocabulary::new(&library.furniture);
    for (class, train, eval) in vocab.counts() {
        assert!(
            train >= 1 && eval >= 1,
            "{class:?} has {train} train / {eval} eval models"
        );
    }
    // The split is a pure function of the ids: the same on a second read.
    let again = Vocabulary::new(&library.furniture);
    let ids = |v: &Vocabulary| {
        v.models
            .iter()
            .map(|m| (m.entry.id.clone(), m.split))
            .collect::<Vec<_>>()
    };
    assert_eq!(ids(&vocab), ids(&again));
    assert_eq!(vocab.models_of(ObjectClass::Chair, Split::Eval).len(), 1);
    assert_eq!(vocab.models_of(ObjectClass::Chair, Split::Train).len(), 2);
}

/// A catalogue entry of the given name and size (centimetres) for the class rules.
fn entry(id: &str, name: &str, width_cm: f64, depth_cm: f64, height_cm: f64) -> FurnitureEntry {
    FurnitureEntry {
        library: "Test".into(),
        id: id.into(),
        name: name.into(),
        category: "Living room".into(),
        tags: Vec::new(),
        model_path: Default::default(),
        width_cm,
        height_cm,
        depth_cm,
        elevation_cm: 0.0,
        model_rotation: None,
        door_or_window: false,
        creator: "Tester".into(),
        license: "CC0".into(),
        format: Default::default(),
        class: None,
    }
}

#[test]
fn held_out_models_shaped_like_another_class_are_left_out_without_moving_any_split() {
    use ObjectClass::*;
    // Each rule on both sides of its boundary (the sizes of real catalogue models).
    let fits = |class, name: &str, w, d, h| misfit(class, &entry("T#x", name, w, d, h)).is_none();
    assert!(fits(Couch, "Sofa", 200.0, 86.5, 88.0));
    assert!(!fits(
        Couch,
        "Opened convertible sofa BZ",
        158.3,
        190.1,
        47.8
    ));
    assert!(fits(Bed, "Bed 90x190", 108.0, 208.0, 70.0));
    assert!(!fits(Bed, "Day bed", 208.0, 97.0, 70.0));
    assert!(fits(Nightstand, "Bedside table", 48.55, 48.1, 45.4));
    assert!(!fits(Nightstand, "Dresser", 170.0, 50.0, 64.7));
    assert!(fits(DiningTable, "Table", 150.0, 65.0, 75.0));
    assert!(!fits(DiningTable, "Children table", 63.0, 48.0, 45.0));
    assert!(!fits(DiningTable, "Dressing table", 85.7, 46.5, 135.9));
    assert!(fits(CoffeeTable, "Coffee table", 143.9, 64.1, 51.1));
    assert!(!fits(CoffeeTable, "Glass table", 161.8, 97.6, 75.0));
    assert!(fits(Chair, "Chair", 40.0, 42.0, 90.0));

    // Nine sofas and six more models named sofas: the nine keep their splits whether the six fit (sofas 85 cm
    // tall) or not (opened sofa beds, 48 cm tall); then the held-out ones are left out and the training ones
    // kept.
    let sofas: Vec<FurnitureEntry> = (0..9)
        .map(|i| entry(&format!("T#sofa{i}"), "Sofa", 200.0, 90.0, 85.0))
        .collect();
    let with = |height_cm| {
        let mut all = sofas.clone();
        all.extend((0..6).map(|i| {
            entry(
                &format!("T#open{i}"),
                "Convertible sofa",
                158.0,
                190.0,
                height_cm,
            )
        }));
        Vocabulary::new(&all)
    };
    let (fitting, opened) = (with(85.0), with(47.8));
    assert!(fitting.left_out.is_empty());
    assert_eq!(fitting.models.len(), 15);
    let split_in = |v: &Vocabulary, id: &str| {
        v.models
            .iter()
            .chain(v.left_out.iter().map(|(m, _)| m))
            .find(|m| m.entry.id == id)
            .map(|m| m.split)
    };
    let mut held_out = 0;
    for i in 0..6 {
        let id = format!("T#open{i}");
        let split = split_in(&fitting, &id);
        assert_eq!(split, split_in(&opened, &id), "{id}");
        let left = opened.left_out.iter().find(|(m, _)| m.entry.id == id);
        if split == Some(Split::Eval) {
            held_out += 1;
            let (model, reason) = left.expect("a held-out misfit is left out");
            assert_eq!(model.class, Couch);
            assert!(reason.contains("sofa bed"), "{reason}");
        } else {
            assert!(left.is_none(), "{id}: training keeps its misfits");
        }
    }
    assert!(
        (1..6).contains(&held_out),
        "both splits are tested: {held_out} held out"
    );
    assert_eq!(opened.left_out.len(), held_out);
    assert_eq!(opened.models.len(), 15 - held_out);
    for i in 0..9 {
        let id = format!("T#sofa{i}");
        assert_eq!(split_in(&fitting, &id), split_in(&opened, &id), "{id}");
    }
}

#[test]
fn models_are_rotated_then_scaled_to_catalogue_size() {
    let (_dir, library) = tiny_library();
    let mut cache = TextureCache::default();
    for entry in library.furniture.iter().take(12) {
        let mesh = load_furniture_mesh(entry, &mut cache).unwrap();
        let (lo, hi) = mesh.bounds();
        let size = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
        let want = [
            entry.width_cm / 100.0,
            entry.height_cm / 100.0,
            entry.depth_cm / 100.0,
        ];
        for k in 0..3 {
            assert!(
                (size[k] as f64 - want[k]).abs() < 1e-4,
                "{}: size {size:?} want {want:?}",
                entry.id
            );
        }
        assert!(lo[1].abs() < 1e-5, "bottom at y = 0");
        assert!(
            (lo[0] + hi[0]).abs() < 1e-4 && (lo[2] + hi[2]).abs() < 1e-4,
            "centred on x and z"
        );
        assert_eq!(mesh.triangles.len(), 12);
    }
    // Model 3 has no MTL file: `usemtl red` takes Java 3D's built-in colour.
    let builtin = load_furniture_mesh(&library.furniture[2], &mut cache).unwrap();
    let d = builtin.materials[builtin.triangle_material[0] as usize].diffuse;
    assert!(
        d[0] > 0.7 && d[1] < 0.2 && d[2] < 0.2,
        "built-in red, got {d:?}"
    );
    // Even-numbered models name `wood.png<TAB>`: the texture must still be found.
    let textured = load_furniture_mesh(&library.furniture[1], &mut cache).unwrap();
    assert!(textured.materials[0].texture.is_some());
}

#[test]
fn missing_assets_are_reported_with_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let err = AssetLibrary::open(dir.path()).unwrap_err().to_string();
    assert!(err.contains("fetch-assets.sh"), "{err}");
    // A model whose OBJ is gone.
    let (_d, library) = tiny_library();
    let mut entry = library.furniture[0].clone();
    entry.model_path = entry.model_path.with_file_name("gone.obj");
    let err = load_furniture_mesh(&entry, &mut TextureCache::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("gone.obj") && err.contains("Tiny#m1"), "{err}");
}

#[test]
fn layouts_are_plausible_for_many_seeds() {
    let (_dir, library) = tiny_library();
    for seed in 0..12 {
        for split in [Split::Train, Split::Eval] {
            let sim = prepare(&library, &config(seed, split, 1)).unwrap();
            let layout = &sim.layout;
            assert!(
                layout.size_m.iter().all(|s| (6.0..=15.0).contains(s)),
                "size {:?}",
                layout.size_m
            );
            let kinds: Vec<RoomKind> = layout.rooms.iter().map(|r| r.kind).collect();
            for k in [
                RoomKind::Kitchen,
                RoomKind::LivingRoom,
                RoomKind::Bedroom,
                RoomKind::Bathroom,
                RoomKind::Hallway,
            ] {
                assert!(kinds.contains(&k), "seed {seed}: no {k:?}");
            }
            for class in [
                ObjectClass::Couch,
                ObjectClass::Bed,
                ObjectClass::Toilet,
                ObjectClass::Refrigerator,
            ] {
                assert!(
                    layout.objects.iter().any(|o| o.class == class),
                    "seed {seed} {split:?}: no {class:?}"
                );
            }
            for (i, a) in layout.objects.iter().enumerate() {
                // The split's models only.
                assert_eq!(sim.vocabulary.models[a.model].split, split);
                let fa = a.footprint();
                assert!(
                    layout.rooms[a.room].rect.contains_rect(&fa),
                    "seed {seed}: {:?} outside its room",
                    a.class
                );
                match a.on {
                    None => {
                        assert!(
                            (a.elevation_m
                                - sim.vocabulary.models[a.model].entry.elevation_cm / 100.0)
                                .abs()
                                < 1e-9
                        );
                        for d in &layout.doors {
                            assert!(
                                !d.clearance().intersects(&fa),
                                "seed {seed}: {:?} blocks a door",
                                a.class
                            );
                        }
                    }
                    Some(p) => {
                        let parent = &layout.objects[p];
                        assert!(
                            (a.elevation_m - parent.top_m()).abs() < 1e-9,
                            "stands on its support"
                        );
                        assert!(parent.footprint().inflate(1e-6).contains_rect(&fa));
                    }
                }
                for b in layout.objects.iter().skip(i + 1) {
                    if a.on == b.on && a.room == b.room {
                        assert!(
                            !fa.inflate(FURNITURE_GAP_M - 1e-6)
                                .intersects(&b.footprint()),
                            "seed {seed}: {:?} overlaps {:?}",
                            a.class,
                            b.class
                        );
                    }
                }
            }
            let grid = WalkableGrid::from_layout(layout);
            assert!(
                grid.all_rooms_reachable(layout),
                "seed {seed}: a room is cut off"
            );
        }
    }
}

/// An L of two boxes 0.8 m high: x 0..2, z 0..0.8 and x 0..0.8, z 0.8..2 (model frame), placed at (10, 0, 20) and
/// turned a quarter about +y. The preview check's ground truth: its mesh covers both arms, not the empty square
/// x, z 0.8..2 that its box holds.
#[test]
fn a_mesh_covers_the_floor_under_it_not_the_empty_corner_of_its_box() {
    let mut mesh = Mesh::default();
    mesh.materials.push(Material::colour([0.5, 0.5, 0.5]));
    mesh.push_box([0.0, 0.0, 0.0], [2.0, 0.8, 0.8], [1.0, 1.0], 0);
    mesh.push_box([0.0, 0.0, 0.8], [0.8, 0.8, 2.0], [1.0, 1.0], 0);
    let yaw = std::f64::consts::FRAC_PI_2;
    let inst = Instance::new(7, std::sync::Arc::new(mesh), yaw, [10.0, 0.0, 20.0]);
    // Model (x, z) to world: rotated by the yaw about +y (x' = cos·x + sin·z, z' = −sin·x + cos·z).
    let at = |x: f64, z: f64| {
        (
            10.0 + yaw.cos() * x + yaw.sin() * z,
            20.0 - yaw.sin() * x + yaw.cos() * z,
        )
    };
    let covers = |x: f64, z: f64, below_m: f64| {
        let (wx, wz) = at(x, z);
        inst.covers_floor_point(wx, wz, below_m)
    };
    assert!(covers(1.5, 0.4, 1.5), "under the first arm");
    assert!(covers(0.4, 1.5, 1.5), "under the second arm");
    assert!(covers(0.4, 0.4, 1.5), "under the corner");
    assert!(
        !covers(1.5, 1.5, 1.5),
        "the empty corner of the box is floor"
    );
    assert!(!covers(2.5, 0.4, 1.5), "outside");
    assert!(!covers(1.5, 0.4, 0.0), "nothing of it is below the floor");
    let world = World {
        instances: vec![inst.clone()],
    };
    assert!(world.instance(7).is_some() && world.instance(8).is_none());
}

/// A wall 3 m in front of the camera, seen straight on and at 30°: depth is planar and matches the pinhole
/// model lernr's map builder uses.
#[test]
fn depth_matches_the_camera_model_on_a_known_wall() {
    let mut mesh = Mesh::default();
    mesh.materials.push(Material::colour([0.5, 0.5, 0.5]));
    // Wall: the plane z = -3 (facing +z), wide and tall.
    mesh.push_box([-50.0, -50.0, -3.2], [50.0, 50.0, -3.0], [1.0, 1.0], 0);
    let world = World {
        instances: vec![Instance::new(
            ID_WALL,
            std::sync::Arc::new(mesh),
            0.0,
            [0.0; 3],
        )],
    };
    let intr = Intrinsics::square_90deg(64);
    let straight = render(&world, &yaw_pose(0.0, 0.0, 0.0, 0.0), &intr, 10.0);
    assert!(
        straight.depth_m.iter().all(|d| (d - 3.0).abs() < 1e-4),
        "planar depth of a fronto-parallel wall"
    );
    assert!(straight.instance.iter().all(|&i| i == ID_WALL));
    let yaw = 30f64.to_radians();
    let (cx, cz) = (0.4, 1.0);
    let pose = yaw_pose(cx, 0.3, cz, yaw);
    let tilted = render(&world, &pose, &intr, 100.0);
    let rays = intr.camera_rays();
    for (i, ray) in rays.iter().enumerate() {
        let d = tilted.depth_m[i] as f64;
        assert!(d > 0.0);
        let p = pose
            * nalgebra::Vector4::new(ray[0] as f64 * d, ray[1] as f64 * d, ray[2] as f64 * d, 1.0);
        assert!(
            (p.z + 3.0).abs() < 2e-3,
            "pixel {i}: back-projected z = {} (want -3)",
            p.z
        );
    }
    // Beyond the depth range: no reading.
    let far = render(&world, &yaw_pose(0.0, 0.0, 9.0, 0.0), &intr, 10.0);
    assert!(far.depth_m.iter().all(|&d| d == 0.0) && far.instance.iter().all(|&i| i == ID_NONE));
}

fn back_project(
    intr: &Intrinsics,
    pose: &nalgebra::Matrix4<f64>,
    u: usize,
    v: usize,
    d: f64,
) -> [f64; 3] {
    let x = (u as f64 - intr.cx) / intr.fx * d;
    let y = -(v as f64 - intr.cy) / intr.fy * d;
    let p = pose * nalgebra::Vector4::new(x, y, -d, 1.0);
    [p.x, p.y, p.z]
}

#[test]
fn instance_pixels_back_project_into_their_objects() {
    let (_dir, library) = tiny_library();
    check_instances_in_boxes(&library, 3, Split::Eval);
}

/// The same check on the real Sweet Home 3D furniture (scripts/fetch-assets.sh; CI fetches it and fails
/// without it, see `common::real_assets_dir`).
#[test]
fn real_furniture_back_projects_into_its_boxes() {
    let Some(dir) = common::real_assets_dir() else {
        return;
    };
    let library = AssetLibrary::open(&dir)
        .unwrap_or_else(|e| panic!("the real furniture in {} does not load: {e}", dir.display()));
    for (seed, split) in [(0, Split::Train), (1, Split::Eval)] {
        check_instances_in_boxes(&library, seed, split);
    }
}

fn check_instances_in_boxes(library: &AssetLibrary, seed: u64, split: Split) {
    check_config_in_boxes(library, &config(seed, split, 120));
}

fn check_config_in_boxes(library: &AssetLibrary, config: &SimConfig) {
    let sim = prepare(library, config).unwrap();
    let intr = sim.config.intrinsics();
    let tol = 0.01;
    let mut object_pixels = 0usize;
    for i in (0..sim.states.len()).step_by(3) {
        let frame = sim.render_frame(i);
        let pose = sim.states[i].camera_to_world(sim.config.walk.camera_height_m);
        for v in 0..frame.height {
            for u in 0..frame.width {
                let k = v * frame.width + u;
                let (id, d) = (frame.instance[k], frame.depth_m[k] as f64);
                if id == ID_NONE {
                    continue;
                }
                let p = back_project(&intr, &pose, u, v, d);
                match id {
                    ID_FLOOR => assert!(p[1].abs() < tol, "floor point at y = {}", p[1]),
                    ID_CEILING => assert!((p[1] - sim.layout.wall_height_m).abs() < tol),
                    ID_WALL => assert!(sim
                        .layout
                        .walls
                        .iter()
                        .any(|w| (0..3).all(|a| p[a] >= w.min[a] - tol && p[a] <= w.max[a] + tol))),
                    _ => {
                        let o = &sim.layout.objects[id as usize - 1];
                        assert_eq!(o.instance_id, id);
                        let (lo, hi) = o.world_box();
                        assert!(
                            (0..3).all(|a| p[a] >= lo[a] - tol && p[a] <= hi[a] + tol),
                            "frame {i} pixel ({u},{v}): {:?} point {p:?} outside its box {lo:?}..{hi:?}",
                            o.class
                        );
                        object_pixels += 1;
                    }
                }
            }
        }
    }
    assert!(
        object_pixels > 1000,
        "the walk sees furniture ({object_pixels} pixels)"
    );
}

/// Training-data stretching: every piece scaled per axis within [1/s, s], its box and footprint the stretched
/// size, its pixels inside that box; the default keeps catalogue sizes; bad factors are refused.
#[test]
fn stretched_furniture_stays_in_its_stretched_boxes() {
    let (_dir, library) = tiny_library();
    let catalogue = |sim: &lernr::sim::scene::Simulation, o: &lernr::sim::layout::PlacedObject| {
        let e = &sim.vocabulary.models[o.model].entry;
        [e.width_cm / 100.0, e.height_cm / 100.0, e.depth_cm / 100.0]
    };
    let plain = prepare(&library, &config(3, Split::Train, 10)).unwrap();
    assert!(!plain.layout.objects.is_empty());
    for o in &plain.layout.objects {
        assert_eq!(o.stretch, [1.0; 3]);
        assert_eq!(o.size_m, catalogue(&plain, o));
    }
    let s = 1.3;
    let mut stretched_cfg = config(3, Split::Train, 120);
    stretched_cfg.layout = LayoutOptions {
        furniture_stretch: s,
        ..LayoutOptions::default()
    };
    let stretched = prepare(&library, &stretched_cfg).unwrap();
    let mut changed = 0;
    for o in &stretched.layout.objects {
        let want = catalogue(&stretched, o);
        for ((size, catalogue_size), stretch) in o.size_m.iter().zip(want).zip(o.stretch) {
            assert!(
                stretch >= 1.0 / s && stretch <= s,
                "{:?}: stretch {:?}",
                o.class,
                o.stretch
            );
            assert!((size - catalogue_size * stretch).abs() < 1e-12);
        }
        changed += usize::from(o.stretch != [1.0; 3]);
    }
    assert!(changed > 0, "the stretch draws factors other than 1");
    check_config_in_boxes(&library, &stretched_cfg);
    assert_layout_refused(&library, "stretch", &[0.9, 2.5, f64::NAN], |o, v| {
        o.furniture_stretch = v
    });
}

/// The training ablation `model_share`: scenes draw only from the first ⌈share · n⌉ (at least one) models of
/// each class (with all of them, the default, scenes do draw later ones); shares outside (0, 1] are refused.
#[test]
fn a_model_share_keeps_scenes_to_the_first_models_of_each_class() {
    use lernr::sim::layout::models_kept;
    for (n, share, want) in [
        (0, 0.5, 0),
        (1, 0.25, 1),
        (3, 0.5, 2),
        (4, 0.25, 1),
        (5, 0.5, 3),
        (10, 1.0, 10),
    ] {
        assert_eq!(models_kept(n, share), want, "{n} models, share {share}");
    }
    let (_dir, library) = tiny_library();
    // For every placed object over a few seeds at `share`: (its model's rank among its class's training
    // models, how many of them share 0.5 keeps, how many there are).
    let ranks = |share: f64| -> Vec<(ObjectClass, usize, usize, usize)> {
        let mut out = Vec::new();
        for seed in 0..6 {
            let mut c = config(seed, Split::Train, 10);
            c.layout.model_share = share;
            let sim = prepare(&library, &c).unwrap();
            let vocab = &sim.vocabulary;
            for o in &sim.layout.objects {
                let class_models: Vec<usize> = (0..vocab.models.len())
                    .filter(|&i| {
                        vocab.models[i].class == o.class && vocab.models[i].split == Split::Train
                    })
                    .collect();
                let rank = class_models.iter().position(|&i| i == o.model).unwrap();
                let n = class_models.len();
                out.push((o.class, rank, models_kept(n, 0.5), n));
            }
        }
        out
    };
    // With every model (the default) some placed piece is one that share 0.5 leaves out, so the check below
    // can fail.
    assert!(
        ranks(1.0).iter().any(|&(_, rank, kept, _)| rank >= kept),
        "with share 1 some piece is beyond the first half of its class's models"
    );
    for (class, rank, kept, n) in ranks(0.5) {
        assert!(
            rank < kept,
            "{class:?}: model {rank} of {n} drawn, {kept} kept"
        );
    }
    assert_layout_refused(&library, "share", &[0.0, -0.5, 1.5, f64::NAN], |o, v| {
        o.model_share = v
    });
}

/// `prepare` refuses every layout option `set` gives a value of `bad`, with an invalid-argument error naming
/// `what`.
fn assert_layout_refused(
    library: &AssetLibrary,
    what: &str,
    bad: &[f64],
    set: impl Fn(&mut LayoutOptions, f64),
) {
    for &value in bad {
        let mut c = config(3, Split::Train, 10);
        set(&mut c.layout, value);
        match prepare(library, &c) {
            Err(lernr::Error::Config(m)) => assert!(m.contains(what), "{m}"),
            Err(e) => panic!("{what} {value}: wrong error {e}"),
            Ok(_) => panic!("{what} {value} accepted"),
        }
    }
}

/// A stretched instance scales the mesh in its own frame, then turns it: with yaw 90° the model's x runs along
/// world −z. Unit stretch is exactly the unstretched transform.
#[test]
fn stretch_scales_in_the_model_frame_before_the_turn() {
    let mut mesh = Mesh::default();
    mesh.materials.push(Material::colour([0.5, 0.5, 0.5]));
    mesh.push_box([-0.5, 0.0, -0.5], [0.5, 1.0, 0.5], [1.0, 1.0], 0);
    let mesh = std::sync::Arc::new(mesh);
    let yaw = std::f64::consts::FRAC_PI_2;
    let t = [3.0, 0.2, -1.0];
    let plain = Instance::new(1, mesh.clone(), yaw, t);
    let unit = Instance::stretched(1, mesh.clone(), [1.0; 3], yaw, t);
    assert_eq!(plain.world_from_model, unit.world_from_model);
    assert_eq!(plain.triangle_shade, unit.triangle_shade);
    let inst = Instance::stretched(1, mesh, [2.0, 1.5, 0.5], yaw, t);
    let extent: Vec<f32> = (0..3)
        .map(|k| inst.bounds_max[k] - inst.bounds_min[k])
        .collect();
    let want = [0.5, 1.5, 2.0];
    for k in 0..3 {
        assert!((extent[k] - want[k]).abs() < 1e-5, "extent {extent:?}");
    }
    assert!(
        (inst.bounds_min[1] - 0.2).abs() < 1e-6,
        "the bottom stays on its elevation"
    );
}

fn files_under(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(files_under(&p));
        } else {
            out.push(p);
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_gives_byte_identical_outputs() {
    let (_dir, library) = tiny_library();
    let out = tempfile::tempdir().unwrap();
    let (a, b) = (out.path().join("a"), out.path().join("b"));
    for dir in [&a, &b] {
        let sim = prepare(&library, &config(7, Split::Train, 40)).unwrap();
        write_simulation(&sim, dir, &|_| {}).unwrap();
    }
    let (fa, fb) = (files_under(&a), files_under(&b));
    assert_eq!(fa.len(), fb.len());
    assert!(fa.len() > 3 * 40, "rgb, depth and instance per frame");
    for (x, y) in fa.iter().zip(&fb) {
        assert_eq!(x.strip_prefix(&a).unwrap(), y.strip_prefix(&b).unwrap());
        assert!(
            std::fs::read(x).unwrap() == std::fs::read(y).unwrap(),
            "{} differs",
            x.display()
        );
    }
    // Another seed gives another apartment.
    let other = prepare(&library, &config(8, Split::Train, 1)).unwrap();
    let first = prepare(&library, &config(7, Split::Train, 1)).unwrap();
    assert_ne!(other.layout.size_m, first.layout.size_m);

    // The written trajectory opens, its instance images match the renderer, scene.json has the ground truth.
    let traj = Trajectory::open(&a).unwrap();
    assert_eq!(traj.len(), 40);
    let frame0 = first_frame_instances(&traj);
    let sim = prepare(&library, &config(7, Split::Train, 40)).unwrap();
    assert_eq!(frame0, sim.render_frame(0).instance);
    let scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("scene.json")).unwrap()).unwrap();
    assert_eq!(scene["format"], "lernr-scene/1");
    assert_eq!(
        scene["objects"].as_array().unwrap().len(),
        sim.layout.objects.len()
    );
    let obj = &scene["objects"][0];
    for key in [
        "class",
        "catalog_id",
        "name",
        "creator",
        "license",
        "box_min_m",
        "box_max_m",
        "footprint_m",
    ] {
        assert!(!obj[key].is_null(), "object field {key}");
    }
    assert!(!scene["attributions"].as_array().unwrap().is_empty());
    assert_eq!(
        scene["navigable_grid"]["cells"].as_array().unwrap().len(),
        sim.grid.rows
    );
    assert!(a.join("scene.png").is_file() && a.join("frames.png").is_file());
}

fn first_frame_instances(traj: &Trajectory) -> Vec<u16> {
    let path = traj.frames[0]
        .instance_path
        .as_ref()
        .expect("instance image recorded");
    load_instance_png(path).unwrap().2
}

#[test]
fn walk_moves_in_small_steps_and_turns_on_free_cells() {
    let (_dir, library) = tiny_library();
    let sim = prepare(&library, &config(2, Split::Train, 400)).unwrap();
    assert_eq!(sim.states.len(), 400);
    for pair in sim.states.windows(2) {
        let step = ((pair[1].x - pair[0].x).powi(2) + (pair[1].z - pair[0].z).powi(2)).sqrt();
        let turn = (pair[1].yaw_rad - pair[0].yaw_rad).abs();
        let turn = turn.min(std::f64::consts::TAU - turn);
        assert!(
            step <= 0.25 + 1e-9 && turn <= 10f64.to_radians() + 1e-9,
            "step {step} m, turn {turn} rad"
        );
        assert!(step < 1e-9 || turn < 1e-9, "one action at a time");
        let (r, c) = sim.grid.cell_of(pair[1].x, pair[1].z).unwrap();
        assert!(sim.grid.is_free(r, c), "walks on navigable cells");
    }
    let rooms_visited: std::collections::BTreeSet<usize> = sim
        .states
        .iter()
        .filter_map(|s| {
            sim.layout
                .rooms
                .iter()
                .position(|r| r.rect.contains(s.x, s.z))
        })
        .collect();
    assert!(
        rooms_visited.len() >= 3,
        "explores several rooms ({rooms_visited:?})"
    );
}

#[test]
fn training_labels_follow_the_instance_images() {
    use lernr::sim::dataset::{
        caption, label_of, label_vocabulary, simulation_frame_labels, MIN_PATCH_PURITY,
    };
    assert_eq!(
        caption(
            Some(RoomKind::Kitchen),
            &[
                ObjectClass::Refrigerator,
                ObjectClass::Oven,
                ObjectClass::Cup
            ]
        ),
        "a kitchen with a refrigerator, an oven and a cup"
    );
    assert_eq!(caption(Some(RoomKind::Hallway), &[]), "a hallway");
    let vocab = label_vocabulary();
    assert_eq!(vocab.len(), ObjectClass::ALL.len() + 3);
    let (_dir, library) = tiny_library();
    let sim = prepare(&library, &config(5, Split::Train, 240)).unwrap();
    assert_eq!(
        label_of(&sim.layout, ID_FLOOR).map(|l| vocab[l as usize].as_str()),
        Some("floor")
    );
    assert_eq!(label_of(&sim.layout, ID_NONE), None);
    let first = &sim.layout.objects[0];
    assert_eq!(
        label_of(&sim.layout, first.instance_id).map(|l| vocab[l as usize].clone()),
        Some(first.class.phrase())
    );
    let (mut labelled, mut crops) = (0, 0);
    for i in (0..sim.states.len()).step_by(6) {
        let (frame, labels) = simulation_frame_labels(&sim, i, 8);
        assert_eq!(labels.patch_labels.len(), 64);
        let p = frame.width / 8;
        for (k, label) in labels.patch_labels.iter().enumerate() {
            let Some(label) = label else { continue };
            labelled += 1;
            let (gx, gy) = (k % 8, k / 8);
            let agree = (gy * p..(gy + 1) * p)
                .flat_map(|y| (gx * p..(gx + 1) * p).map(move |x| (x, y)))
                .filter(|&(x, y)| {
                    label_of(&sim.layout, frame.instance[y * frame.width + x]) == Some(*label)
                })
                .count();
            assert!(
                agree as f32 >= MIN_PATCH_PURITY * (p * p) as f32,
                "patch {k} of frame {i}"
            );
        }
        for crop in &labels.crops {
            crops += 1;
            let [x0, y0, x1, y1] = crop.bbox;
            let inside = (y0..=y1)
                .flat_map(|y| (x0..=x1).map(move |x| (x, y)))
                .filter(|&(x, y)| frame.instance[y * frame.width + x] == crop.instance_id)
                .count();
            assert_eq!(
                inside, crop.pixels,
                "every pixel of the object lies in its box"
            );
            assert_eq!(
                sim.layout.objects[crop.instance_id as usize - 1].class,
                crop.class
            );
            assert!(
                labels.caption.contains(&crop.class.phrase()),
                "{} names {:?}",
                labels.caption,
                crop.class
            );
        }
        assert!(labels.room.is_some(), "the camera stands in a room");
    }
    assert!(
        labelled > 200 && crops > 5,
        "{labelled} labelled patches, {crops} crops"
    );
}
