//! The picture in docs/imagenet-bridge.md: real photographs, each with the phrase the household model ranks
//! first with the ImageNet bridge alone (`--bridge 1`, "B:") and with the trained heads alone (`--bridge 0`,
//! "H:"), among
//! the 20 household classes, "a cat", "a person", "a rocket", "a motorcycle" and "a clock"; green where it is
//! what the photograph shows.
//!
//! `cargo run --release --example bridge_photos -- OUT.png` (the fixtures in ../shared/fixtures/images and
//! the photographs of scripts/fetch-photos.sh in ~/.cache/lernr/photos or $LERNR_PHOTOS).

use std::path::PathBuf;

use lernr::core::draw::draw_text;
use lernr::vl::imagenet::BridgeSource;
use lernr::vl::{HouseholdVl, VisionLanguage};

fn first_phrase(
    vl: &HouseholdVl,
    image: &image::RgbImage,
    phrases: &[&str],
) -> anyhow::Result<String> {
    let e = vl.embed_image(image)?;
    let texts = vl.embed_texts(phrases)?;
    let best = texts
        .iter()
        .map(|t| t.iter().zip(&e).map(|(a, b)| a * b).sum::<f32>())
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(0, |(i, _)| i);
    Ok(phrases[best].to_string())
}

fn main() -> anyhow::Result<()> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "bridge_photos.png".into());
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let load = |weight: f32| {
        HouseholdVl::load_with_bridge(
            &root.join(lernr::models::household::DEFAULT_HOUSEHOLD_DIR),
            &root.join(lernr::models::minilm::DEFAULT_MINILM_DIR),
            Some(&BridgeSource {
                labels_dir: root.join(lernr::vl::imagenet::DEFAULT_IMAGENET_LABELS_DIR),
                ..BridgeSource::with_weight(weight)
            }),
        )
    };
    let (bridge, heads) = (load(1.0)?, load(0.0)?);
    let fixtures = root.join("../shared/fixtures/images");
    let photos = std::env::var_os("LERNR_PHOTOS")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(std::env::var("HOME").unwrap_or_default()).join(".cache/lernr/photos")
        });
    let cases = [
        (fixtures.join("coffee.png"), "a cup"),
        (fixtures.join("chelsea.png"), "a cat"),
        (fixtures.join("rocket.jpg"), "a rocket"),
        (fixtures.join("astronaut.png"), "a person"),
        (photos.join("motorcycle_left.png"), "a motorcycle"),
        (photos.join("clock_motion.png"), "a clock"),
        (photos.join("camera.png"), "a person"),
    ];
    let mut phrases: Vec<String> = lernr::core::labels::ObjectClass::ALL
        .iter()
        .map(|c| format!("a {}", c.phrase()))
        .collect();
    phrases.extend(
        ["a cat", "a person", "a rocket", "a motorcycle", "a clock"]
            .iter()
            .map(|s| s.to_string()),
    );
    let refs: Vec<&str> = phrases.iter().map(String::as_str).collect();
    let (tile, text_h, gap) = (220u32, 44u32, 10u32);
    let mut sheet = image::RgbImage::from_pixel(
        gap + cases.len() as u32 * (tile + gap),
        gap + tile + text_h + gap,
        image::Rgb([255, 255, 255]),
    );
    for (i, (path, truth)) in cases.iter().enumerate() {
        let im = image::open(path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
            .to_rgb8();
        let x = gap + i as u32 * (tile + gap);
        let thumb = image::imageops::resize(&im, tile, tile, image::imageops::FilterType::Triangle);
        image::imageops::overlay(&mut sheet, &thumb, x as i64, gap as i64);
        for (row, (who, vl)) in [("B", &bridge), ("H", &heads)].iter().enumerate() {
            let said = first_phrase(vl, &im, &refs)?;
            let colour = if said == *truth {
                [0, 140, 0]
            } else {
                [200, 0, 0]
            };
            let y = (gap + tile + 6 + row as u32 * 18) as i64;
            draw_text(
                &mut sheet,
                x as i64,
                y,
                &format!("{who}: {said}"),
                2,
                colour,
            );
        }
    }
    sheet.save(&out)?;
    println!("wrote {out}");
    Ok(())
}
