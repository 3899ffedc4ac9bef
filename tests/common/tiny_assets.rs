//! A tiny Sweet Home 3D-style asset folder made on the fly: one catalogue of box-shaped models covering every
//! simulator class (textured, coloured, rotated, off-centre OBJ units, an MTL line ending in a tab, an
//! ISO-8859-1 name) and a texture catalogue. Same layout as `scripts/fetch-assets.sh` writes.
#![allow(dead_code)]

use std::path::Path;

/// (name, category, width, depth, height, elevation) in cm, and how many models of it.
const MODELS: &[(&str, &str, f64, f64, f64, f64, usize)] = &[
    ("Chair", "Living room", 45.0, 50.0, 90.0, 0.0, 3),
    ("Sofa", "Living room", 200.0, 90.0, 85.0, 0.0, 2),
    ("Plant", "Living room", 40.0, 40.0, 110.0, 0.0, 3),
    ("Bed", "Bedroom", 160.0, 200.0, 60.0, 0.0, 2),
    ("Toilets unit", "Bathroom", 40.0, 65.0, 75.0, 0.0, 2),
    ("TV", "Living room", 100.0, 20.0, 60.0, 0.0, 2),
    ("Washbasin", "Bathroom", 60.0, 45.0, 30.0, 55.0, 2),
    ("Sink", "Kitchen", 100.0, 60.0, 90.0, 0.0, 2),
    ("Fridge", "Kitchen", 70.0, 65.0, 180.0, 0.0, 2),
    ("Oven", "Kitchen", 60.0, 60.0, 85.0, 0.0, 2),
    ("Table", "Living room", 140.0, 85.0, 75.0, 0.0, 2),
    ("Bath", "Bathroom", 170.0, 75.0, 55.0, 0.0, 2),
    ("Bookcase", "Living room", 80.0, 35.0, 180.0, 0.0, 2),
    ("Coffee cup", "Kitchen", 10.0, 10.0, 10.0, 0.0, 2),
    ("Lamp", "Lights", 30.0, 30.0, 50.0, 0.0, 2),
    ("Wardrobe", "Bedroom", 120.0, 60.0, 200.0, 0.0, 2),
    ("Bedside table", "Bedroom", 45.0, 40.0, 50.0, 0.0, 2),
    ("Coffee table", "Living room", 100.0, 60.0, 45.0, 0.0, 2),
    ("TV stand", "Living room", 140.0, 45.0, 50.0, 0.0, 2),
    ("Lower cabinet", "Kitchen", 60.0, 60.0, 85.0, 0.0, 2),
    ("Desk", "Office", 120.0, 60.0, 75.0, 0.0, 2),
    // Not placed: an outdoor chair, a car, a door.
    ("Chair", "Exterior", 50.0, 50.0, 80.0, 0.0, 1),
    ("Car", "Vehicles", 400.0, 180.0, 150.0, 0.0, 1),
    ("Door", "Doors and windows", 90.0, 10.0, 210.0, 0.0, 1),
];

fn checker(path: &Path, a: [u8; 3], b: [u8; 3]) {
    let img = image::RgbImage::from_fn(16, 16, |x, y| {
        image::Rgb(if (x / 4 + y / 4) % 2 == 0 { a } else { b })
    });
    img.save(path).unwrap();
}

/// A box OBJ spanning `lo..hi` (arbitrary units: the loader rescales), with UVs and one material.
fn box_obj(lo: [f64; 3], hi: [f64; 3], builtin_material: Option<&str>) -> String {
    let mut s = match builtin_material {
        None => String::from("mtllib model.mtl\n"),
        Some(_) => String::new(),
    };
    for k in 0..8 {
        let x = if k & 1 == 0 { lo[0] } else { hi[0] };
        let y = if k & 2 == 0 { lo[1] } else { hi[1] };
        let z = if k & 4 == 0 { lo[2] } else { hi[2] };
        s += &format!("v {x} {y} {z}\n");
    }
    s += "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n";
    s += &format!("usemtl {}\n", builtin_material.unwrap_or("surface"));
    // Faces as quads (1-based), each with the four UVs.
    for f in [
        [1, 2, 4, 3],
        [5, 7, 8, 6],
        [1, 5, 6, 2],
        [3, 4, 8, 7],
        [1, 3, 7, 5],
        [2, 6, 8, 4],
    ] {
        s += &format!("f {}/1 {}/2 {}/3 {}/4\n", f[0], f[1], f[2], f[3]);
    }
    s
}

/// Writes the asset folder under `root`.
pub fn write_tiny_assets(root: &Path) {
    let lib = root.join("furniture/TinyLib");
    std::fs::create_dir_all(&lib).unwrap();
    let mut props: Vec<u8> =
        b"# tiny test catalogue\nid=Test#Tiny\nname=Tiny\nlicense=CC0 test models\n".to_vec();
    let mut n = 0;
    for (name, category, w, d, h, elev, count) in MODELS {
        for k in 0..*count {
            n += 1;
            let dir = lib.join(format!("m{n}"));
            std::fs::create_dir_all(&dir).unwrap();
            // Off-centre, non-metric OBJ units; the loader must centre and rescale.
            let scale = 3.0 + k as f64;
            let rotated = n % 5 == 0;
            // A rotated model is authored with x and z swapped; modelRotation turns it back.
            let (ox, oz) = if rotated { (*d, *w) } else { (*w, *d) };
            let lo = [2.0, 5.0, -1.0];
            let hi = [
                2.0 + ox / 100.0 * scale,
                5.0 + h / 100.0 * scale,
                -1.0 + oz / 100.0 * scale,
            ];
            // Model 3 has no MTL file and names a Java 3D built-in material, as Sweet Home 3D's own models do.
            let builtin = (n == 3).then_some("red");
            std::fs::write(dir.join("model.obj"), box_obj(lo, hi, builtin)).unwrap();
            let mtl = if n % 2 == 0 {
                checker(&dir.join("wood.png"), [150, 100, 60], [120, 80, 40]);
                "newmtl surface\nKd 0.8 0.8 0.8\nmap_Kd wood.png\t\n".to_string()
            } else {
                format!("newmtl surface\nKd {:.2} 0.4 0.3\n", (n % 7) as f64 / 7.0)
            };
            std::fs::write(dir.join("model.mtl"), mtl).unwrap();
            let display = name.to_string();
            let mut entry = format!(
                "\nid#{n}=Tiny#m{n}\nname#{n}={display}\ncategory#{n}={category}\nmodel#{n}=/m{n}/model.obj\n\
                 width#{n}={w}\ndepth#{n}={d}\nheight#{n}={h}\nelevation#{n}={elev}\ncreator#{n}=Tester {n}\n\
                 doorOrWindow#{n}={}\n",
                *category == "Doors and windows"
            );
            if rotated {
                entry += &format!("modelRotation#{n}=0 0 1 0 1 0 -1 0 0\n");
            }
            props.extend_from_slice(entry.as_bytes());
        }
    }
    // An ISO-8859-1 byte (é = 0xE9) in a tag, as the real catalogues have.
    props.extend_from_slice(b"tags#1=Caf\xe9, Seat\n");
    std::fs::write(lib.join("PluginFurnitureCatalog.properties"), props).unwrap();

    let tex_dir = root.join("sweethome3d/com/eteks/sweethome3d/io/resources/textures");
    std::fs::create_dir_all(&tex_dir).unwrap();
    checker(&tex_dir.join("wood.jpg.png"), [170, 120, 70], [140, 95, 55]);
    checker(&tex_dir.join("tiles.png"), [220, 220, 220], [180, 180, 190]);
    let textures = "id=Test#Textures\nlicense=test textures\n\
        id#1=Tiny#wood\nname#1=Wooden floor\ncategory#1=Floor\nimage#1=/com/eteks/sweethome3d/io/resources/textures/wood.jpg.png\nwidth#1=50\nheight#1=50\ncreator#1=Tester\n\
        id#2=Tiny#tiles\nname#2=Grey tiles\ncategory#2=Floor\nimage#2=/com/eteks/sweethome3d/io/resources/textures/tiles.png\nwidth#2=30\nheight#2=30\ncreator#2=Tester\n\
        id#3=Tiny#walltiles\nname#3=Beige tiles\ncategory#3=Wall\nimage#3=/com/eteks/sweethome3d/io/resources/textures/tiles.png\nwidth#3=20\nheight#3=20\ncreator#3=Tester\n";
    std::fs::write(
        root.join("sweethome3d/com/eteks/sweethome3d/io/DefaultTexturesCatalog.properties"),
        textures,
    )
    .unwrap();
}
