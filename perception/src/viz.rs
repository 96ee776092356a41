//! Interpretability images: the BEV semantic map (official class colours), the
//! offset field as optical-flow colours, waypoint/target markers and attention
//! heat maps over the camera crops.
//!
//! BEV images follow the official agent's visualisation grid: `res x res` queries
//! with `x_px` and `y_px` both spanning `-axis/2 ..= axis/2` (`linspace`), image
//! column = x index, image row = y index, so forward (smaller `y_px`) is up and
//! the ego origin (`y_px = offset`) is on the bottom edge.

use image::{Rgb, RgbImage};
use nalgebra::Point2;
use neat_models::bev::ego_m_to_bev_px;
use neat_models::grid::{linspace, Query};
use neat_models::NeatConfig;

/// Official NEAT class colours: unlabeled, obstacle, road, red light, green light.
pub const CLASS_COLOURS: [[u8; 3]; 5] = [
    [0, 0, 0],
    [0, 0, 255],
    [128, 64, 128],
    [255, 0, 0],
    [0, 255, 0],
];

/// Colour of class `k` (classes beyond the official five are drawn grey).
pub fn class_colour(k: usize) -> [u8; 3] {
    CLASS_COLOURS.get(k).copied().unwrap_or([128, 128, 128])
}

/// The `res x res` BEV query grid at time `t`, row-major (row = y, col = x).
pub fn bev_grid(cfg: &NeatConfig, res: usize, t: f32) -> Vec<Query> {
    let half = cfg.axis_px / 2.0;
    let xs = linspace(-half, half, res);
    let ys = linspace(-half, half, res);
    let mut out = Vec::with_capacity(res * res);
    for &y in &ys {
        for &x in &xs {
            out.push([x, y, t]);
        }
    }
    out
}

/// Image pixel `(col, row)` of a BEV pixel point on the [`bev_grid`] image.
pub fn bev_px_to_image(p: Point2<f32>, cfg: &NeatConfig, res: usize) -> (f32, f32) {
    let half = cfg.axis_px / 2.0;
    let scale = (res.max(2) - 1) as f32 / cfg.axis_px;
    ((p.x + half) * scale, (p.y + half) * scale)
}

/// Image pixel of an ego-frame point in metres (NEAT convention).
pub fn ego_m_to_image(p_m: [f32; 2], cfg: &NeatConfig, res: usize) -> (f32, f32) {
    bev_px_to_image(ego_m_to_bev_px(Point2::new(p_m[0], p_m[1]), cfg), cfg, res)
}

/// Semantic map from occupancy logits `[K][res*res]`: argmax (first maximum) per query.
pub fn semantic_image(occupancy: &[f32], num_class: usize, res: usize) -> RgbImage {
    let n = res * res;
    RgbImage::from_fn(res as u32, res as u32, |x, y| {
        let q = y as usize * res + x as usize;
        let mut best = 0;
        for k in 1..num_class {
            if occupancy[k * n + q] > occupancy[best * n + q] {
                best = k;
            }
        }
        Rgb(class_colour(best))
    })
}

/// The Middlebury optical-flow colour wheel (Baker et al., ICCV 2007): hue
/// segments red-yellow 15, yellow-green 6, green-cyan 4, cyan-blue 11,
/// blue-magenta 13, magenta-red 6, each ramped linearly in 0..255.
pub fn colour_wheel() -> Vec<[f32; 3]> {
    // (length, start colour, end colour) of each hue segment.
    let segments: [(usize, [f32; 3], [f32; 3]); 6] = [
        (15, [255.0, 0.0, 0.0], [255.0, 255.0, 0.0]),
        (6, [255.0, 255.0, 0.0], [0.0, 255.0, 0.0]),
        (4, [0.0, 255.0, 0.0], [0.0, 255.0, 255.0]),
        (11, [0.0, 255.0, 255.0], [0.0, 0.0, 255.0]),
        (13, [0.0, 0.0, 255.0], [255.0, 0.0, 255.0]),
        (6, [255.0, 0.0, 255.0], [255.0, 0.0, 0.0]),
    ];
    let mut wheel = Vec::with_capacity(55);
    for (len, from, to) in segments {
        for i in 0..len {
            let f = i as f32 / len as f32;
            let mut c = [0.0; 3];
            for ch in 0..3 {
                // floor of the ramp, as in the reference colour wheel
                c[ch] = if from[ch] == to[ch] {
                    from[ch]
                } else if to[ch] > from[ch] {
                    (255.0 * f).floor()
                } else {
                    255.0 - (255.0 * f).floor()
                };
            }
            wheel.push(c);
        }
    }
    wheel
}

/// Colours a flow field `(u, v)` (row-major `w x h`), normalised by its largest
/// magnitude: hue = direction, saturation = magnitude (white = no motion).
pub fn flow_image(u: &[f32], v: &[f32], w: usize, h: usize) -> RgbImage {
    let wheel = colour_wheel();
    let n = wheel.len();
    let rad_max = u
        .iter()
        .zip(v)
        .map(|(a, b)| (a * a + b * b).sqrt())
        .fold(0.0f32, f32::max);
    let norm = rad_max + 1e-5;
    RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let i = y as usize * w + x as usize;
        let (fu, fv) = (u[i] / norm, v[i] / norm);
        let rad = (fu * fu + fv * fv).sqrt();
        let angle = (-fv).atan2(-fu) / std::f32::consts::PI;
        let fk = (angle + 1.0) / 2.0 * (n - 1) as f32;
        let k0 = (fk.floor() as usize).min(n - 1);
        let k1 = if k0 + 1 == n { 0 } else { k0 + 1 };
        let f = fk - k0 as f32;
        let mut out = [0u8; 3];
        for ch in 0..3 {
            let c0 = wheel[k0][ch] / 255.0;
            let c1 = wheel[k1][ch] / 255.0;
            let mut c = (1.0 - f) * c0 + f * c1;
            c = if rad <= 1.0 {
                1.0 - rad * (1.0 - c)
            } else {
                c * 0.75
            };
            out[ch] = (255.0 * c).floor().clamp(0.0, 255.0) as u8;
        }
        Rgb(out)
    })
}

/// Draws a filled disc of `radius_px` at `(cx, cy)` (clipped to the image).
pub fn draw_disc(img: &mut RgbImage, cx: f32, cy: f32, radius_px: f32, colour: [u8; 3]) {
    let r = radius_px.max(0.5);
    let (w, h) = (img.width() as i64, img.height() as i64);
    let x0 = (cx - r).floor() as i64;
    let x1 = (cx + r).ceil() as i64;
    let y0 = (cy - r).floor() as i64;
    let y1 = (cy + r).ceil() as i64;
    for y in y0.max(0)..=y1.min(h - 1) {
        for x in x0.max(0)..=x1.min(w - 1) {
            let dx = x as f32 - cx;
            let dy = y as f32 - cy;
            if dx * dx + dy * dy <= r * r {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            }
        }
    }
}

/// Scales an image up by an integer factor (nearest neighbour), for legibility.
pub fn upscale(img: &RgbImage, factor: u32) -> RgbImage {
    let f = factor.max(1);
    RgbImage::from_fn(img.width() * f, img.height() * f, |x, y| {
        *img.get_pixel(x / f, y / f)
    })
}

/// A heat colour (black-red-yellow-white) for `v` in 0..1.
pub fn heat(v: f32) -> [u8; 3] {
    let v = v.clamp(0.0, 1.0) * 3.0;
    let r = v.min(1.0);
    let g = (v - 1.0).clamp(0.0, 1.0);
    let b = (v - 2.0).clamp(0.0, 1.0);
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

/// The attention of one query over the camera tokens, drawn over the crops.
///
/// `crops` is the encoder input `[S][3][crop][crop]` (0..255), `attention` the
/// query's weights over the `S * va * ha` tokens (token = image * anchors +
/// row * ha + col, the official token order). The result shows, for time step
/// `seq_index`, left | front | right side by side (the official display order),
/// each anchor cell tinted by its weight normalised by the largest weight.
pub fn attention_over_cameras(
    crops: &[f32],
    attention: &[f32],
    cfg: &NeatConfig,
    seq_index: usize,
) -> RgbImage {
    let c = cfg.crop_px as usize;
    let plane = 3 * c * c;
    let cams = cfg.num_camera;
    let anchors = cfg.anchors();
    let (va, ha) = (cfg.vert_anchors, cfg.horz_anchors);
    let max_w = attention.iter().copied().fold(f32::MIN_POSITIVE, f32::max);
    // Display order left, front, right (camera slots are front, left, right).
    let order: Vec<usize> = if cams == 3 { vec![1, 0, 2] } else { vec![0] };
    let mut out = RgbImage::new((c * order.len()) as u32, c as u32);
    for (panel, &cam) in order.iter().enumerate() {
        let image_slot = seq_index * cams + cam;
        let src = &crops[image_slot * plane..(image_slot + 1) * plane];
        for y in 0..c {
            for x in 0..c {
                let tok = image_slot * anchors + (y * va / c) * ha + (x * ha / c);
                let wgt = attention[tok] / max_w;
                let hc = heat(wgt);
                let mut px = [0u8; 3];
                for ch in 0..3 {
                    let base = src[ch * c * c + y * c + x] * 0.5;
                    let v = base + 0.5 * hc[ch] as f32;
                    px[ch] = v.clamp(0.0, 255.0) as u8;
                }
                out.put_pixel((panel * c + x) as u32, y as u32, Rgb(px));
            }
        }
    }
    out
}

/// Encodes an image as PNG bytes.
pub fn png_bytes(img: &RgbImage) -> Result<Vec<u8>, image::ImageError> {
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)?;
    Ok(buf.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_wheel_has_55_entries_and_pure_hues() {
        let w = colour_wheel();
        assert_eq!(w.len(), 55);
        assert_eq!(w[0], [255.0, 0.0, 0.0]);
        assert_eq!(w[15], [255.0, 255.0, 0.0]);
        assert_eq!(w[21], [0.0, 255.0, 0.0]);
        assert_eq!(w[25], [0.0, 255.0, 255.0]);
        assert_eq!(w[36], [0.0, 0.0, 255.0]);
        assert_eq!(w[49], [255.0, 0.0, 255.0]);
        assert_eq!(w[1][1], (255.0f32 / 15.0).floor());
    }

    #[test]
    fn flow_colours_encode_direction_and_magnitude() {
        // zero flow is white; unit flow in +x and -x differ; magnitude saturates.
        let u = [0.0, 1.0, -1.0, 0.5];
        let v = [0.0, 0.0, 0.0, 0.0];
        let img = flow_image(&u, &v, 4, 1);
        assert_eq!(img.get_pixel(0, 0).0, [255, 255, 255]);
        assert_ne!(img.get_pixel(1, 0).0, img.get_pixel(2, 0).0);
        let half = img.get_pixel(3, 0).0;
        let full = img.get_pixel(1, 0).0;
        assert!(half.iter().zip(full.iter()).all(|(h, f)| h >= f));
        assert_ne!(half, full);
    }

    #[test]
    fn semantic_argmax_and_grid_geometry() {
        let cfg = NeatConfig::default();
        let g = bev_grid(&cfg, 3, 2.0);
        assert_eq!(g[0], [-128.0, -128.0, 2.0]);
        assert_eq!(g[1], [0.0, -128.0, 2.0]);
        assert_eq!(g[3], [-128.0, 0.0, 2.0]);
        // ego origin (0 m, 0 m) = (0 px, 128 px) -> centre column, bottom row.
        let (x, y) = ego_m_to_image([0.0, 0.0], &cfg, 101);
        assert!((x - 50.0).abs() < 1e-4 && (y - 100.0).abs() < 1e-4);
        let n = 1;
        let mut occ = vec![0.0; 5 * n];
        occ[2] = 1.0;
        assert_eq!(
            semantic_image(&occ, 5, 1).get_pixel(0, 0).0,
            CLASS_COLOURS[2]
        );
    }

    #[test]
    fn disc_is_clipped() {
        let mut img = RgbImage::new(5, 5);
        draw_disc(&mut img, 0.0, 0.0, 1.5, [9, 9, 9]);
        assert_eq!(img.get_pixel(0, 0).0, [9, 9, 9]);
        assert_eq!(img.get_pixel(4, 4).0, [0, 0, 0]);
        draw_disc(&mut img, -50.0, 70.0, 2.0, [1, 1, 1]);
    }
}
