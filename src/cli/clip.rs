//! `lernr clip`: embed texts or pictures with the vision-language model, to debug prompts.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::common::*;
use clap::Subcommand;

#[derive(Subcommand)]
pub(super) enum ClipCommand {
    /// Text embeddings: cosine similarities printed, or `text_embeds` written with -o.
    Text {
        #[command(flatten)]
        clip: ClipArgs,
        texts: Vec<String>,
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    /// Image embeddings (`image_embeds`) or dense features (`dense` [N, H, W, D]) of pictures; with --text,
    /// cosine similarities to those texts.
    Image {
        #[command(flatten)]
        clip: ClipArgs,
        images: Vec<PathBuf>,
        #[arg(long)]
        dense: bool,
        /// Input side for --dense (default the model's image size).
        #[arg(long)]
        size: Option<usize>,
        /// Texts to compare with.
        #[arg(long)]
        text: Vec<String>,
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
}

pub(super) fn run_clip(cmd: ClipCommand) -> Result<()> {
    match cmd {
        ClipCommand::Text {
            clip,
            texts,
            output,
        } => {
            let vl = load_vl(&clip.source())?;
            if texts.is_empty() {
                bail!("give at least one text");
            }
            let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
            let e = vl.embed_texts(&refs)?;
            match output {
                Some(p) => {
                    write_f32_tensors(&p, &[("text_embeds", vec![e.len(), vl.dim()], e.concat())])
                }
                None => {
                    print_similarities(&texts, &texts, &e, &e);
                    Ok(())
                }
            }
        }
        ClipCommand::Image {
            clip,
            images,
            dense,
            size,
            text,
            output,
        } => {
            let args = ClipArgs {
                dense_size: size.or(clip.dense_size),
                ..clip
            };
            let vl = load_vl(&args.source())?;
            if images.is_empty() {
                bail!("give at least one image");
            }
            let imgs = images
                .iter()
                .map(|p| {
                    Ok(lernr::core::image::open_image(p)
                        .map_err(anyhow::Error::msg)
                        .with_context(|| format!("reading {}", p.display()))?
                        .to_rgb8())
                })
                .collect::<Result<Vec<_>>>()?;
            let names: Vec<String> = images.iter().map(|p| p.display().to_string()).collect();
            if dense {
                let s = args.dense_size.unwrap_or(224);
                let frames: Vec<Vec<f32>> = imgs
                    .iter()
                    .map(|im| {
                        let small = image::imageops::resize(
                            im,
                            s as u32,
                            s as u32,
                            image::imageops::FilterType::Triangle,
                        );
                        let n = s * s;
                        let mut v = vec![0f32; 3 * n];
                        for (i, p) in small.pixels().enumerate() {
                            for c in 0..3 {
                                v[c * n + i] = p[c] as f32 / 255.0;
                            }
                        }
                        v
                    })
                    .collect();
                let refs: Vec<&[f32]> = frames.iter().map(|f| f.as_slice()).collect();
                let d = vl.dense_frames(&refs, s, s)?;
                let (gh, gw, dim) = (d[0].grid_h, d[0].grid_w, d[0].dim);
                let flat: Vec<f32> = d.iter().flat_map(|f| f.data.iter().copied()).collect();
                match output {
                    Some(p) => {
                        write_f32_tensors(&p, &[("dense", vec![d.len(), gh, gw, dim], flat)])
                    }
                    None => {
                        println!("dense features: {} images x {gh} x {gw} patches x {dim} (use -o to save)", d.len());
                        Ok(())
                    }
                }
            } else {
                let e = imgs
                    .iter()
                    .map(|im| vl.embed_image(im))
                    .collect::<lernr::Result<Vec<_>>>()?;
                if !text.is_empty() {
                    let refs: Vec<&str> = text.iter().map(String::as_str).collect();
                    let t = vl.embed_texts(&refs)?;
                    print_similarities(&names, &text, &e, &t);
                }
                match output {
                    Some(p) => write_f32_tensors(
                        &p,
                        &[("image_embeds", vec![e.len(), vl.dim()], e.concat())],
                    ),
                    None if text.is_empty() => {
                        print_similarities(&names, &names, &e, &e);
                        Ok(())
                    }
                    None => Ok(()),
                }
            }
        }
    }
}

pub(super) fn write_f32_tensors(path: &Path, items: &[(&str, Vec<usize>, Vec<f32>)]) -> Result<()> {
    use safetensors::tensor::TensorView;
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = items
        .iter()
        .map(|(n, s, v)| {
            (
                n.to_string(),
                s.clone(),
                v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            )
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(n, s, b)| {
            Ok((
                n.clone(),
                TensorView::new(safetensors::Dtype::F32, s.clone(), b)?,
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    lernr::core::fsutil::write_atomic(path, &safetensors::serialize(views, None)?)?;
    println!("wrote {}", path.display());
    Ok(())
}

fn print_similarities(rows: &[String], cols: &[String], a: &[Vec<f32>], b: &[Vec<f32>]) {
    let width = rows.iter().map(|r| r.len()).max().unwrap_or(0).min(40);
    for (i, r) in rows.iter().enumerate() {
        let label: String = r.chars().take(40).collect();
        print!("{label:<width$}");
        for (j, _) in cols.iter().enumerate() {
            let c: f32 = a[i].iter().zip(&b[j]).map(|(x, y)| x * y).sum();
            print!("  {c:+.4}");
        }
        println!();
    }
    println!("(cosine similarities; columns: {})", cols.join(" | "));
}
