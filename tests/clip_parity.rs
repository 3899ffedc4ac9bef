//! CLIP parity with OpenAI's `clip/model.py` (`../shared/fixtures/clip-tiny/reference.safetensors`) and with
//! candle-transformers' independent CLIP on the same weights.

mod common;

use candle_core::{Device, Tensor};
use common::{max_abs_diff, shared_dir, Fixture};
use lernr::models::clip::preprocess::{preprocess_image, stack_pixels, ClipTokenizer};
use lernr::models::clip::{ClipConfig, ClipModel};

struct Clip {
    model: ClipModel,
    tok: ClipTokenizer,
    fx: Fixture,
    prompts: Vec<String>,
    images: Vec<std::path::PathBuf>,
}

fn clip() -> Option<Clip> {
    let shared = shared_dir()?;
    let dir = shared.join("fixtures/clip-tiny");
    let config = ClipConfig::from_json_file(&dir.join("config.json")).unwrap();
    let model = ClipModel::load(&dir.join("model.safetensors"), &config).unwrap();
    let tok = ClipTokenizer::from_file(&shared.join("models/clip/tokenizer.json"), 77).unwrap();
    let raw: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    let prompts = raw["prompts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect();
    let images = raw["images"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| shared.join("fixtures/images").join(p.as_str().unwrap()))
        .collect();
    Some(Clip {
        model,
        tok,
        fx: Fixture::load(&dir.join("reference.safetensors")),
        prompts,
        images,
    })
}

fn tensor(fx: &Fixture, name: &str) -> Tensor {
    Tensor::from_slice(fx.get(name), fx.shape(name), &Device::Cpu).unwrap()
}

fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na: f32 = a.iter().map(|x| x * x).sum::<f32>().sqrt();
    let nb: f32 = b.iter().map(|x| x * x).sum::<f32>().sqrt();
    dot / (na * nb)
}

fn reference_ids(c: &Clip) -> Vec<Vec<u32>> {
    c.fx.get("input_ids")
        .chunks(77)
        .map(|r| r.iter().map(|v| *v as u32).collect())
        .collect()
}

#[test]
fn token_ids_match() {
    let Some(c) = clip() else { return };
    for (p, want) in c.prompts.iter().zip(reference_ids(&c)) {
        assert_eq!(c.tok.encode_padded(p).unwrap(), want, "prompt '{p}'");
    }
    // truncation keeps the end token
    let long = "word ".repeat(200);
    let ids = c.tok.encode(&long).unwrap();
    assert_eq!(ids.len(), 77);
    assert_eq!(ids[76], lernr::models::clip::CLIP_EOT);
}

#[test]
fn embeddings_match_openai() {
    let Some(c) = clip() else { return };
    let img = flat(
        &c.model
            .embed_pixels(&tensor(&c.fx, "pixel_values"))
            .unwrap(),
    );
    let d_img = max_abs_diff(&img, c.fx.get("image_embeds"));
    let txt = flat(&c.model.embed_token_ids(&reference_ids(&c)).unwrap());
    let d_txt = max_abs_diff(&txt, c.fx.get("text_embeds"));
    eprintln!("image_embeds max|diff| = {d_img:.3e}, text_embeds max|diff| = {d_txt:.3e}");
    assert!(d_img <= 1e-4 && d_txt <= 1e-4);
}

#[test]
fn maskclip_dense_matches_openai() {
    let Some(c) = clip() else { return };
    for (pix, want) in [
        ("pixel_values", "maskclip_dense"),
        ("pixel_values_2x", "maskclip_dense_2x"),
    ] {
        let dense = c.model.dense_image_features(&tensor(&c.fx, pix)).unwrap();
        assert_eq!(dense.dims(), c.fx.shape(want));
        let d = max_abs_diff(&flat(&dense), c.fx.get(want));
        eprintln!("{want} max|diff| = {d:.3e}");
        assert!(d <= 1e-4, "{want}: {d}");
    }
}

#[test]
fn raw_images_through_our_preprocessing() {
    let Some(c) = clip() else { return };
    let pixels: Vec<Vec<f32>> = c
        .images
        .iter()
        .map(|p| preprocess_image(&image::open(p).unwrap().to_rgb8(), 224))
        .collect();
    // Against OpenAI's preprocessing (PIL bicubic, torchvision's sizes and crop): at most one 8-bit grey level
    // apart (Pillow's fixed-point rounding), in a tiny share of values.
    let ours = pixels.concat();
    let theirs = c.fx.get("pixel_values");
    let d_pix = max_abs_diff(&ours, theirs);
    let one_level = 1.0
        / 255.0
        / lernr::models::clip::preprocess::CLIP_STD
            .iter()
            .fold(1f32, |m, &s| m.min(s));
    let differing = ours
        .iter()
        .zip(theirs)
        .filter(|(a, b)| (*a - *b).abs() > 1e-5)
        .count();
    eprintln!(
        "preprocessing against OpenAI's: max|diff| {d_pix:.4} (one grey level = {one_level:.4}), {differing} of {} values differ",
        ours.len()
    );
    assert!(d_pix <= one_level + 1e-5, "pixels differ by {d_pix}");
    assert!(differing * 1000 <= ours.len(), "{differing} values differ");
    let emb = flat(
        &c.model
            .embed_pixels(&stack_pixels(&pixels, 224, 224).unwrap())
            .unwrap(),
    );
    let want = c.fx.get("image_embeds");
    for i in 0..3 {
        let cos = cosine(&emb[i * 64..(i + 1) * 64], &want[i * 64..(i + 1) * 64]);
        eprintln!("image {i}: cosine with the reference embedding = {cos:.5} (pixel max|diff| {d_pix:.3})");
        assert!(cos >= 0.99, "image {i}: cosine {cos}");
    }
}

#[test]
fn agrees_with_candle_transformers_clip() {
    use candle_transformers::models::clip as ct;
    let Some(c) = clip() else { return };
    let shared = shared_dir().unwrap();
    let text_config = ct::text_model::ClipTextConfig {
        vocab_size: 49408,
        embed_dim: 128,
        activation: ct::text_model::Activation::QuickGelu,
        intermediate_size: 512,
        max_position_embeddings: 77,
        pad_with: None,
        num_hidden_layers: 3,
        num_attention_heads: 2,
        projection_dim: 64,
    };
    let vision_config = ct::vision_model::ClipVisionConfig {
        embed_dim: 128,
        activation: ct::text_model::Activation::QuickGelu,
        intermediate_size: 512,
        num_hidden_layers: 3,
        num_attention_heads: 2,
        projection_dim: 64,
        num_channels: 3,
        image_size: 224,
        patch_size: 32,
    };
    let cfg = ct::ClipConfig {
        text_config,
        vision_config,
        logit_scale_init_value: 2.6592,
        image_size: 224,
    };
    let vb = unsafe {
        candle_nn::VarBuilder::from_mmaped_safetensors(
            &[shared.join("fixtures/clip-tiny/model.safetensors")],
            candle_core::DType::F32,
            &Device::Cpu,
        )
    }
    .unwrap();
    let theirs = ct::ClipModel::new(vb, &cfg).unwrap();
    let pixels = tensor(&c.fx, "pixel_values");
    let d_img = max_abs_diff(
        &flat(&c.model.embed_pixels(&pixels).unwrap()),
        &flat(&theirs.get_image_features(&pixels).unwrap()),
    );
    let ids = reference_ids(&c);
    let ids_t = Tensor::from_vec(ids.concat(), (ids.len(), 77), &Device::Cpu).unwrap();
    let d_txt = max_abs_diff(
        &flat(&c.model.embed_token_ids(&ids).unwrap()),
        &flat(&theirs.get_text_features(&ids_t).unwrap()),
    );
    eprintln!(
        "vs candle-transformers: image max|diff| = {d_img:.3e}, text max|diff| = {d_txt:.3e}"
    );
    assert!(d_img <= 1e-4 && d_txt <= 1e-4);
}

#[test]
fn bad_clip_inputs_are_rejected() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    // a tokenizer.json that is not CLIP's
    let bogus = tmp.path().join("tokenizer.json");
    std::fs::write(&bogus, "{\"not\": \"a tokenizer\"}").unwrap();
    let e = ClipTokenizer::from_file(&bogus, 77)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("tokenizer.json"), "{e}");
    // weights with a mis-shaped tensor: the tiny model loaded with the ViT-B/32 config
    let e = ClipModel::load(
        &shared.join("fixtures/clip-tiny/model.safetensors"),
        &ClipConfig::vit_b32(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        e.contains("model.safetensors") && e.contains("shape"),
        "{e}"
    );
    // a weights file with a missing tensor
    let bytes = std::fs::read(shared.join("fixtures/clip-tiny/model.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let kept: Vec<_> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| n != "visual_projection.weight")
        .collect();
    let missing = tmp.path().join("missing.safetensors");
    std::fs::write(&missing, safetensors::serialize(kept, None).unwrap()).unwrap();
    let cfg = ClipConfig::from_json_file(&shared.join("fixtures/clip-tiny/config.json")).unwrap();
    let e = ClipModel::load(&missing, &cfg).err().unwrap().to_string();
    assert!(e.contains("visual_projection"), "{e}");
    // an empty text batch
    let model =
        ClipModel::load(&shared.join("fixtures/clip-tiny/model.safetensors"), &cfg).unwrap();
    assert!(model.embed_token_ids(&[]).is_err());
}

#[test]
fn f16_weights_load() {
    let Some(shared) = shared_dir() else { return };
    let dir = shared.join("fixtures/clip-tiny");
    let tensors =
        candle_core::safetensors::load(dir.join("model.safetensors"), &Device::Cpu).unwrap();
    let half: std::collections::HashMap<String, Tensor> = tensors
        .into_iter()
        .map(|(n, t)| (n, t.to_dtype(candle_core::DType::F16).unwrap()))
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("model.safetensors");
    candle_core::safetensors::save(&half, &path).unwrap();
    let config = ClipConfig::from_json_file(&dir.join("config.json")).unwrap();
    let model = ClipModel::load(&path, &config).unwrap();
    let fx = Fixture::load(&dir.join("reference.safetensors"));
    let emb = flat(&model.embed_pixels(&tensor(&fx, "pixel_values")).unwrap());
    let want = fx.get("image_embeds");
    for i in 0..3 {
        let cos = cosine(&emb[i * 64..(i + 1) * 64], &want[i * 64..(i + 1) * 64]);
        assert!(cos > 0.999, "f16 weights: cosine {cos}");
    }
}
