//! `neat-rt bev`: interpretability images of one frame. For every time step t
//! of the plan grid, the BEV semantic map (official class colours) and the
//! offset field as optical-flow colours, with the predicted waypoints (red, the
//! one of step t larger) and the target point (blue); plus the attention of one
//! chosen BEV location over the three camera crops.
//!
//! Everything is computed before the first file is written; each PNG is
//! written atomically.

use crate::cli::infer::{parse_finite, parse_point, single_frame_and_model, CameraFiles};
use anyhow::{bail, Context};
use neat_models::bev::ego_m_to_bev_px;
use neat_models::manifest::write_atomic;
use neat_perception::image::RgbImage;
use neat_perception::viz::{
    attention_over_cameras, bev_grid, draw_disc, ego_m_to_image, flow_image, png_bytes,
    semantic_image, upscale,
};
use std::path::PathBuf;

/// Arguments of `neat-rt bev`.
#[derive(clap::Args)]
pub struct Args {
    /// Model directory (encoder.onnx, field.onnx, manifest.json).
    #[arg(long)]
    pub model: PathBuf,
    /// Front camera image.
    #[arg(long)]
    pub front: PathBuf,
    /// Left camera image.
    #[arg(long)]
    pub left: PathBuf,
    /// Right camera image.
    #[arg(long)]
    pub right: PathBuf,
    /// Ego speed, m/s.
    #[arg(long, allow_hyphen_values = true)]
    pub speed: String,
    /// Route target point `X,Y`, metres, NEAT ego convention.
    #[arg(long, allow_hyphen_values = true)]
    pub target: String,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// BEV grid resolution (queries per side; official visualisation uses 100).
    #[arg(long, default_value_t = 100)]
    pub res: usize,
    /// BEV location `X,Y` (metres, NEAT ego convention) whose attention is drawn;
    /// default: the first predicted waypoint.
    #[arg(long, allow_hyphen_values = true)]
    pub attend: Option<String>,
    /// Time step of the attended location (default: seq_len, the first future step).
    #[arg(long)]
    pub attend_t: Option<String>,
    /// Threads of tract's executor.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

fn to_u8_crop(crops: &[f32], slot: usize, crop: usize) -> RgbImage {
    let plane = crop * crop;
    let base = slot * 3 * plane;
    RgbImage::from_fn(crop as u32, crop as u32, |x, y| {
        let i = y as usize * crop + x as usize;
        let px = |c: usize| crops[base + c * plane + i].clamp(0.0, 255.0) as u8;
        neat_perception::image::Rgb([px(0), px(1), px(2)])
    })
}

/// Runs `neat-rt bev`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(2..=400).contains(&args.res) {
        bail!("--res {}: must be in 2..=400", args.res);
    }
    let attend = args
        .attend
        .as_deref()
        .map(|s| parse_point("--attend", s))
        .transpose()?;
    let attend_t = args
        .attend_t
        .as_deref()
        .map(|s| parse_finite("--attend-t", s))
        .transpose()?;
    let cameras = CameraFiles {
        front: &args.front,
        left: &args.left,
        right: &args.right,
    };
    let (frame, mut perception) = single_frame_and_model(
        &args.model,
        args.threads,
        cameras,
        &args.speed,
        &args.target,
    )?;
    let cfg = perception.config().clone();
    let out = perception.run(&frame)?;
    let res = args.res;
    let factor = (400 / res).max(1) as u32;
    let marker = 1.5 * factor as f32;
    let to_img = |p: [f32; 2]| {
        let (x, y) = ego_m_to_image(p, &cfg, res);
        ((x + 0.5) * factor as f32, (y + 0.5) * factor as f32)
    };
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    for t in 0..cfg.tot_len() {
        let grid = bev_grid(&cfg, res, t as f32);
        let maps = perception
            .field_maps(&grid, false)
            .with_context(|| format!("BEV grid at t={t}"))?;
        let n = res * res;
        let sem = semantic_image(&maps.occupancy, cfg.num_class, res);
        let flow = flow_image(&maps.offsets[..n], &maps.offsets[n..], res, res);
        for (kind, img) in [("semantic", sem), ("flow", flow)] {
            let mut img = upscale(&img, factor);
            let (tx, ty) = to_img(frame.target_point_m);
            draw_disc(&mut img, tx, ty, marker * 1.3, [0, 0, 255]);
            for (i, w) in out.plan_means_m.iter().enumerate() {
                let (x, y) = to_img(*w);
                let r = if i == t { marker * 1.6 } else { marker };
                if i >= cfg.seq_len || i == t {
                    draw_disc(&mut img, x, y, r, [255, 0, 0]);
                }
            }
            files.push((format!("{kind}_t{t}.png"), png_bytes(&img)?));
        }
    }
    let seq = cfg.seq_len;
    let at_m = attend.unwrap_or_else(|| out.waypoints_m.first().copied().unwrap_or([0.0, 0.0]));
    let at_t = attend_t.unwrap_or(seq as f32);
    let at_px = ego_m_to_bev_px(nalgebra_point(at_m), &cfg);
    let maps = perception
        .field_maps(&[[at_px.x, at_px.y, at_t]], true)
        .context("attention query")?;
    // field_maps with attention always returns it.
    let attention = maps.attention.unwrap_or_default();
    let crops = perception.encoder_images();
    let att = attention_over_cameras(crops, &attention, &cfg, seq - 1);
    files.push(("attention.png".to_string(), png_bytes(&att)?));
    let crop = cfg.crop_px as usize;
    let cams = cfg.num_camera;
    let mut strip = RgbImage::new((crop * cams) as u32, crop as u32);
    let order: &[usize] = if cams == 3 { &[1, 0, 2] } else { &[0] };
    for (panel, &cam) in order.iter().enumerate() {
        let img = to_u8_crop(crops, (seq - 1) * cams + cam, crop);
        for (x, y, p) in img.enumerate_pixels() {
            strip.put_pixel(x + (panel * crop) as u32, y, *p);
        }
    }
    files.push(("crops.png".to_string(), png_bytes(&strip)?));
    {
        let mut marked = upscale(
            &semantic_image(
                &perception
                    .field_maps(&bev_grid(&cfg, res, at_t), false)?
                    .occupancy,
                cfg.num_class,
                res,
            ),
            factor,
        );
        let (x, y) = to_img(at_m);
        draw_disc(&mut marked, x, y, marker * 2.0, [255, 255, 255]);
        draw_disc(&mut marked, x, y, marker, [0, 0, 0]);
        files.push(("attention_location.png".to_string(), png_bytes(&marked)?));
    }

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("--out {}: cannot create", args.out.display()))?;
    for (name, bytes) in &files {
        write_atomic(&args.out.join(name), bytes)?;
    }
    println!(
        "wrote {} PNGs to {} (BEV {res}x{res}, t = 0..{}; attention of ({:.2}, {:.2}) m at t={at_t})",
        files.len(),
        args.out.display(),
        cfg.tot_len() - 1,
        at_m[0],
        at_m[1]
    );
    Ok(())
}

fn nalgebra_point(p: [f32; 2]) -> neat_models::bev::EgoPointM {
    neat_models::bev::EgoPointM::new(p[0], p[1])
}
