//! A strip: the three views side by side with the perception result drawn
//! on the front view.

use super::Vote;
use anyhow::Context;
use neat_models::bev::EgoPointM;
use neat_plant::{CameraViews, Renderer, View};
use plotters::prelude::*;

/// The slot of each view in a strip, counted from the left (indexed by
/// [`View::index`]: front in the middle, left, right).
pub const STRIP_SLOT: [u32; 3] = [1, 0, 2];

/// Colour of the drawn waypoints.
pub(super) const WAYPOINT_RGB: RGBColor = RGBColor(0, 230, 255);

/// The strip of `views` (left | front | right) with `vote` drawn on the
/// front view: waypoints projected onto the ground, and a box at the top left
/// of the front view, red for a red-light vote, green for none, grey without
/// a result.
pub fn compose_strip(
    renderer: &Renderer,
    views: &CameraViews,
    vote: &Vote,
    label: &str,
) -> anyhow::Result<image::RgbImage> {
    let (w, h) = (views.width_px as usize, views.height_px as usize);
    let mut buf = vec![0u8; 3 * w * h * 3];
    for view in View::ALL {
        let x0 = STRIP_SLOT[view.index()] as usize * w;
        for (row, src) in views.view(view).chunks_exact(3 * w).enumerate() {
            let at = (row * 3 * w + x0) * 3;
            buf[at..at + 3 * w].copy_from_slice(src);
        }
    }
    {
        let root =
            BitMapBackend::with_buffer(&mut buf, (3 * w as u32, h as u32)).into_drawing_area();
        let front = root.clone().shrink(
            (STRIP_SLOT[View::Front.index()] * w as u32, 0),
            (w as u32, h as u32),
        );
        let plot = |e| anyhow::anyhow!("drawing the strip: {e:?}");
        let (colour, text) = match vote {
            Vote::Ok {
                red_light: true, ..
            } => (RGBColor(230, 20, 20), "red light"),
            Vote::Ok { .. } => (RGBColor(20, 190, 60), "no red light"),
            Vote::None => (RGBColor(128, 128, 128), "no result"),
        };
        front
            .draw(&Rectangle::new([(6, 6), (30, 30)], colour.filled()))
            .map_err(plot)?;
        if let Vote::Ok { waypoints, .. } = vote {
            let pts: Vec<(i32, i32)> = waypoints
                .iter()
                .filter_map(|&[x, y]| renderer.project_ego(View::Front, EgoPointM::new(x, y)))
                .filter(|p| p.x.abs() < 1e5 && p.y.abs() < 1e5)
                .map(|p| (p.x as i32, p.y as i32))
                .collect();
            front
                .draw(&PathElement::new(pts.clone(), WAYPOINT_RGB.stroke_width(2)))
                .map_err(plot)?;
            for p in pts {
                front
                    .draw(&Circle::new(p, 4, WAYPOINT_RGB.filled()))
                    .map_err(plot)?;
            }
        }
        if crate::cli::report::register_font() {
            let style = ("sans-serif", 15).into_font().color(&WHITE);
            front
                .draw(&Text::new(format!("{text}   {label}"), (38, 12), style))
                .map_err(plot)?;
        }
        root.present().map_err(plot)?;
    }
    image::RgbImage::from_raw(3 * w as u32, h as u32, buf).context("strip buffer size")
}

/// File stem of a picture taken at plant time `time_ns`: `<prefix>-t<seconds>s`.
pub fn file_stem(prefix: &str, time_ns: u64) -> String {
    format!("{prefix}-t{:07.1}s", time_ns as f64 * 1e-9)
}
