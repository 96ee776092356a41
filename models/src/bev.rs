//! Bird's-eye-view (BEV) coordinate conventions of NEAT.
//!
//! Two frames matter:
//! - **Ego frame, metres** (the official NEAT convention, as the agent feeds the
//!   network): origin at the vehicle, `x` lateral (positive to the right), `y`
//!   longitudinal with *forward negative*. The official agent computes the route
//!   target as `R(compass + pi/2)^T (wp - pos)`; waypoints from `plan` use the
//!   same frame. The controller flips `y` to make forward positive.
//! - **BEV pixels**: what the network's queries live in. `x_px = x_m / res`,
//!   `y_px = y_m / res + offset_px`, with `res = 1/5.5 m/px`, `offset_px = 128`,
//!   so the ego origin is at (0, 128) and forward points have `y_px < 128`.
//!   Time `t` is the third query coordinate, in frame steps (0 = now).

use crate::NeatConfig;
use nalgebra::Point2;

/// A point in the ego frame, metres (NEAT convention: x right, y forward-negative).
pub type EgoPointM = Point2<f32>;
/// A point in BEV pixels (what field queries and offsets use).
pub type BevPointPx = Point2<f32>;

/// Converts an ego-frame point in metres to BEV pixels, exactly as the official
/// `decode` treats the target point (divide by resolution, then `y += offset`).
pub fn ego_m_to_bev_px(p: EgoPointM, cfg: &NeatConfig) -> BevPointPx {
    let res = cfg.resolution_m_per_px;
    Point2::new(p.x / res, p.y / res + cfg.offset_px)
}

/// Converts a BEV pixel point back to the ego frame in metres, exactly as the
/// official `plan` does (scale by resolution, then `y -= offset * resolution`).
pub fn bev_px_to_ego_m(p: BevPointPx, cfg: &NeatConfig) -> EgoPointM {
    let res = cfg.resolution_m_per_px;
    let offset_m = (cfg.offset_px as f64 * res as f64) as f32;
    Point2::new(p.x * res, p.y * res - offset_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_transform_matches_official() {
        let cfg = NeatConfig::default();
        let px = ego_m_to_bev_px(Point2::new(1.0, -11.0), &cfg);
        assert!((px.x - 5.5).abs() < 1e-5);
        assert!((px.y - (128.0 - 60.5)).abs() < 1e-4);
        let back = bev_px_to_ego_m(px, &cfg);
        assert!((back.x - 1.0).abs() < 1e-5 && (back.y + 11.0).abs() < 1e-4);
    }
}
