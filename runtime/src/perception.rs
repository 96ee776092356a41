//! The perception side as the control task sees it: a result type published
//! with its capture timestamp, a trait for anything that produces results
//! (the NEAT model, or scripted waypoints), and ego-motion compensation.

use nalgebra::{Isometry2, Point2, Vector2};
use neat_models::Waypoints;

/// One perception result, `Copy` so it travels through a latest-value cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PerceptionResult {
    /// Sequence number (0 = none published yet).
    pub seq: u64,
    /// Monotonic capture time of the camera frame, ns.
    pub capture_ns: u64,
    /// Monotonic time inference finished, ns.
    pub done_ns: u64,
    /// Future waypoints, metres, NEAT ego frame at capture time
    /// (x right, y forward-negative).
    pub waypoints: [[f32; 2]; neat_models::MAX_PRED_LEN],
    /// Number of valid entries in `waypoints`.
    pub len: u8,
    /// Red-light query count above the model's threshold (> 0 = red light).
    pub red_light: bool,
    /// The producer reported an error for this frame.
    pub error: bool,
}

impl PerceptionResult {
    /// "Nothing yet": `seq == 0`, never fresh.
    pub const NONE: PerceptionResult = PerceptionResult {
        seq: 0,
        capture_ns: 0,
        done_ns: 0,
        waypoints: [[0.0; 2]; neat_models::MAX_PRED_LEN],
        len: 0,
        red_light: false,
        error: false,
    };

    /// Builds a result from decoded waypoints.
    pub fn new(seq: u64, capture_ns: u64, done_ns: u64, wps: &[[f32; 2]], red_light: bool) -> Self {
        let mut r = Self::NONE;
        r.seq = seq;
        r.capture_ns = capture_ns;
        r.done_ns = done_ns;
        let n = wps.len().min(neat_models::MAX_PRED_LEN);
        r.waypoints[..n].copy_from_slice(&wps[..n]);
        r.len = n as u8;
        r.red_light = red_light;
        r
    }

    /// An error marker for frame `seq`.
    pub fn failed(seq: u64, capture_ns: u64, done_ns: u64) -> Self {
        let mut r = Self::NONE;
        r.seq = seq;
        r.capture_ns = capture_ns;
        r.done_ns = done_ns;
        r.error = true;
        r
    }

    /// The valid waypoints (a `len` set beyond the capacity reads as full).
    pub fn waypoints(&self) -> &[[f32; 2]] {
        &self.waypoints[..(self.len as usize).min(neat_models::MAX_PRED_LEN)]
    }

    /// Distance of the farthest waypoint from the ego, m (0 without waypoints;
    /// NaN when a coordinate is NaN).
    pub fn farthest_waypoint_m(&self) -> f32 {
        self.waypoints()
            .iter()
            .map(|w| w[0].hypot(w[1]))
            .fold(0.0, |a: f32, d| if d.is_nan() || d > a { d } else { a })
    }

    /// True if every waypoint coordinate is finite.
    pub fn is_finite(&self) -> bool {
        self.waypoints()
            .iter()
            .all(|w| w[0].is_finite() && w[1].is_finite())
    }
}

/// Ego state at a frame's capture, given to perception producers.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EgoState {
    /// Monotonic capture time, ns.
    pub now_ns: u64,
    /// Speed, m/s (the network's velocity input).
    pub speed_mps: f32,
    /// Route target point, metres, NEAT ego frame (the network's target input).
    pub target_m: [f32; 2],
}

/// Outcome of one perception run.
#[derive(Debug, Clone, PartialEq)]
pub enum Perceived {
    /// Waypoints (NEAT ego frame at capture) and the red-light flag.
    Ok {
        /// Future waypoints, metres.
        waypoints: Waypoints,
        /// A red light is detected.
        red_light: bool,
    },
    /// The model produced NaN or infinity.
    NonFinite,
    /// The frame source or inference failed.
    Failed,
    /// The frame source has no more frames.
    Exhausted,
}

/// Anything that turns the current scene into waypoints: the NEAT model, or
/// a script. Runs on the perception thread (real-time mode) or synchronously
/// inside each lockstep tick. May allocate: it is not on the control path.
pub trait PerceptionSource: Send {
    /// Runs perception for a frame captured at `ego.now_ns`.
    fn perceive(&mut self, ego: &EgoState) -> Perceived;

    /// Why the last [`Perceived::Failed`] failed, if the source knows.
    fn last_error(&self) -> Option<&str> {
        None
    }

    /// Exposure time of the frame the last [`perceive`](Self::perceive)
    /// ran on, CLOCK_MONOTONIC ns, where the frame source stamps one (V4L2
    /// cameras); `None`: the frame's capture time is when it was taken.
    fn capture_ns(&self) -> Option<u64> {
        None
    }

    /// The camera health the source publishes (V4L2 cameras), which the
    /// control task sends as `NEAT_CameraStatus`; `None`: no cameras, and
    /// no such message on the bus.
    fn camera_status(&self) -> Option<std::sync::Arc<neat_cameras::SharedStatus>> {
        None
    }
}

impl PerceptionResult {
    /// Stamps a [`Perceived`] outcome into a publishable result.
    pub fn from_perceived(seq: u64, capture_ns: u64, done_ns: u64, p: &Perceived) -> Self {
        match p {
            Perceived::Ok {
                waypoints,
                red_light,
            } => Self::new(seq, capture_ns, done_ns, waypoints, *red_light),
            Perceived::NonFinite => {
                let mut r = Self::new(
                    seq,
                    capture_ns,
                    done_ns,
                    &[[f32::NAN; 2], [f32::NAN; 2]],
                    false,
                );
                r.error = false;
                r
            }
            Perceived::Failed | Perceived::Exhausted => Self::failed(seq, capture_ns, done_ns),
        }
    }
}

/// A boxed source (chosen at run time: model or script) is a source.
impl<P: PerceptionSource + ?Sized> PerceptionSource for Box<P> {
    fn perceive(&mut self, ego: &EgoState) -> Perceived {
        (**self).perceive(ego)
    }

    fn last_error(&self) -> Option<&str> {
        (**self).last_error()
    }

    fn capture_ns(&self) -> Option<u64> {
        (**self).capture_ns()
    }

    fn camera_status(&self) -> Option<std::sync::Arc<neat_cameras::SharedStatus>> {
        (**self).camera_status()
    }
}

/// Scripted perception: waypoints and red light from a closure (e.g. the
/// plant's route geometry and a red-light schedule), without the network's cost.
pub struct ScriptedPerception<F>
where
    F: FnMut(&EgoState) -> Perceived + Send,
{
    script: F,
}

impl<F> ScriptedPerception<F>
where
    F: FnMut(&EgoState) -> Perceived + Send,
{
    /// Wraps a script.
    pub fn new(script: F) -> Self {
        Self { script }
    }
}

impl<F> PerceptionSource for ScriptedPerception<F>
where
    F: FnMut(&EgoState) -> Perceived + Send,
{
    fn perceive(&mut self, ego: &EgoState) -> Perceived {
        (self.script)(ego)
    }
}

/// Moves waypoints from the ego frame at capture into the ego frame now,
/// assuming constant `speed_mps` and `yaw_rate_rps` over `dt_s` (a circular
/// arc). Frames are NEAT's (x right, y forward-negative); yaw rate positive
/// turning left (counter-clockwise seen from above).
pub fn compensate_ego_motion(wps: &mut [[f32; 2]], speed_mps: f32, yaw_rate_rps: f32, dt_s: f32) {
    if !(speed_mps.is_finite() && yaw_rate_rps.is_finite() && dt_s.is_finite()) || dt_s <= 0.0 {
        return;
    }
    let dyaw = yaw_rate_rps * dt_s;
    let dist = speed_mps * dt_s;
    // Displacement in a right-handed vehicle frame (x forward, y left).
    let (fwd, left) = if dyaw.abs() < 1e-6 {
        (dist, 0.0)
    } else {
        let r = dist / dyaw;
        (r * dyaw.sin(), r * (1.0 - dyaw.cos()))
    };
    // Pose of "now" in the capture frame; points go capture -> now by its inverse.
    let now_in_capture = Isometry2::new(Vector2::new(fwd, left), dyaw);
    let to_now = now_in_capture.inverse();
    for w in wps.iter_mut() {
        // NEAT (x right, y forward-negative) -> vehicle (forward, left).
        let p = Point2::new(-w[1], -w[0]);
        let q = to_now * p;
        w[0] = -q.y;
        w[1] = -q.x;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn farthest_waypoint_and_a_len_beyond_capacity() {
        let mut r = PerceptionResult::new(1, 0, 0, &[[3.0, -4.0], [0.0, -2.0]], false);
        assert_eq!(r.farthest_waypoint_m(), 5.0);
        assert_eq!(PerceptionResult::NONE.farthest_waypoint_m(), 0.0);
        r.waypoints[1] = [f32::NAN, 0.0];
        assert!(r.farthest_waypoint_m().is_nan());
        // `len` is a public field: a hand-built result that overstates it
        // reads as full, never as an out-of-bounds slice.
        r.len = 200;
        assert_eq!(r.waypoints().len(), neat_models::MAX_PRED_LEN);
    }

    #[test]
    fn straight_motion_brings_waypoints_closer() {
        let mut w = [[0.0, -2.0], [1.0, -4.0]];
        compensate_ego_motion(&mut w, 10.0, 0.0, 0.1);
        assert!(
            (w[0][1] + 1.0).abs() < 1e-5 && w[0][0].abs() < 1e-6,
            "{w:?}"
        );
        assert!((w[1][1] + 3.0).abs() < 1e-5 && (w[1][0] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn left_turn_rotates_points_to_the_right() {
        // After yawing left in place (speed 0), a point straight ahead appears to the right.
        let mut w = [[0.0, -10.0]];
        compensate_ego_motion(&mut w, 0.0, std::f32::consts::FRAC_PI_2, 1.0);
        assert!(
            (w[0][0] - 10.0).abs() < 1e-4 && w[0][1].abs() < 1e-4,
            "{w:?}"
        );
    }

    #[test]
    fn arc_motion_matches_geometry() {
        // Quarter circle of radius 5 m to the left: end at (5 fwd, 5 left), heading +90 deg.
        let r = 5.0f32;
        let w_rps = 0.5f32;
        let dt = std::f32::consts::FRAC_PI_2 / w_rps;
        // Capture-frame point at (fwd 5, left 5) is the new origin.
        let mut w = [[-5.0, -5.0]];
        compensate_ego_motion(&mut w, r * w_rps, w_rps, dt);
        assert!(w[0][0].abs() < 1e-4 && w[0][1].abs() < 1e-4, "{w:?}");
    }

    #[test]
    fn non_finite_inputs_leave_waypoints() {
        let mut w = [[1.0, -2.0]];
        compensate_ego_motion(&mut w, f32::NAN, 0.0, 0.1);
        compensate_ego_motion(&mut w, 1.0, 0.0, -1.0);
        assert_eq!(w, [[1.0, -2.0]]);
    }

    #[test]
    fn result_finiteness() {
        let r = PerceptionResult::new(1, 0, 0, &[[0.0, -1.0], [f32::NAN, -2.0]], false);
        assert_eq!(r.waypoints().len(), 2);
        assert!(!r.is_finite());
        assert!(PerceptionResult::new(1, 0, 0, &[[0.0, -1.0]], true).is_finite());
    }
}
