//! A strip: the three views side by side with the perception result drawn
//! on the front view.

use super::Vote;
use anyhow::Context;
use neat_models::bev::EgoPointM;
use neat_plant::{CameraViews, Renderer, View};

/// The slot of each view in a strip, counted from the left (indexed by
/// [`View::index`]: front in the middle, left, right).
pub const STRIP_SLOT: [u32; 3] = [1, 0, 2];

/// Colour of the drawn waypoints.
pub(super) const WAYPOINT_RGB: [u8; 3] = [0, 230, 255];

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
    let (square_rgb, text) = match vote {
        Vote::Ok {
            red_light: true, ..
        } => ([230, 20, 20], "red light"),
        Vote::Ok { .. } => ([20, 190, 60], "no red light"),
        Vote::None => ([128, 128, 128], "no result"),
    };
    let path_px: Vec<(i32, i32)> = match vote {
        Vote::Ok { waypoints, .. } => waypoints
            .iter()
            .filter_map(|&[x, y]| renderer.project_ego(View::Front, EgoPointM::new(x, y)))
            .filter(|p| p.x.abs() < 1e5 && p.y.abs() < 1e5)
            .map(|p| (p.x as i32, p.y as i32))
            .collect(),
        Vote::None => Vec::new(),
    };
    let marks = crate::plot::Marks {
        origin_px: (0, 0),
        size_px: (w as u32, h as u32),
        square_rgb,
        label: &format!("{text}   {label}"),
        path_px: &path_px,
        path_rgb: WAYPOINT_RGB,
    };
    // Drawn on a copy of the front view alone, so that a mark at its edge
    // (a waypoint dot, a long label) is cut there and never covers a side view.
    let mut front = views.view(View::Front).to_vec();
    crate::plot::draw_marks(&mut front, (w as u32, h as u32), &marks)
        .context("drawing the strip")?;
    let mut buf = vec![0u8; 3 * w * h * 3];
    for view in View::ALL {
        let x0 = STRIP_SLOT[view.index()] as usize * w;
        let src = if view == View::Front {
            &front[..]
        } else {
            views.view(view)
        };
        for (row, src) in src.chunks_exact(3 * w).enumerate() {
            let at = (row * 3 * w + x0) * 3;
            buf[at..at + 3 * w].copy_from_slice(src);
        }
    }
    image::RgbImage::from_raw(3 * w as u32, h as u32, buf).context("strip buffer size")
}

/// File stem of a picture taken at plant time `time_ns`: `<prefix>-t<seconds>s`.
pub fn file_stem(prefix: &str, time_ns: u64) -> String {
    format!("{prefix}-t{:07.1}s", time_ns as f64 * 1e-9)
}
