//! The plant's rendered camera views in the binary: a [`FrameSource`] that
//! renders the simulated vehicle's pose for perception, a perception wrapper
//! that queues strips, and a writer thread that turns poses into PNGs (the
//! three views, or one strip with the predicted waypoints and the red-light
//! vote drawn on the front view).
//!
//! This adapter lives in the binary so that `neat-plant` needs no
//! perception crate and `neat-perception` no plant.

mod strip;
mod v4l2_out;
mod writer;

pub use v4l2_out::V4l2Out;
pub use writer::{SceneSpec, ViewJob, ViewSubmitter, ViewWriter};

use neat_models::Waypoints;
use neat_perception::{CameraFrame, FrameSource, PerceptionError};
use neat_plant::can::VehicleNode;
use neat_plant::{RenderPose, Renderer, View};
use neat_runtime::perception::{EgoState, Perceived, PerceptionSource};
use std::sync::{Arc, Mutex};

/// A pose that was rendered (or is to be), at plant time `time_ns`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeenPose {
    /// Plant time, ns.
    pub time_ns: u64,
    /// The pose and light phase.
    pub pose: RenderPose,
}

/// The last pose a frame was rendered for, shared with the strip writer.
pub type LastPose = Arc<Mutex<Option<SeenPose>>>;

/// Perception's frames from the plant: the three views of the vehicle's
/// current pose, at the official 400x300 (the centre crop follows in
/// perception), speed and route target from the plant.
pub struct PlantFrameSource {
    node: Arc<Mutex<VehicleNode>>,
    renderer: Arc<Renderer>,
    last: LastPose,
    index: u64,
}

impl PlantFrameSource {
    /// Renders `node`'s plant with `renderer`; each rendered pose is stored in `last`.
    pub fn new(node: Arc<Mutex<VehicleNode>>, renderer: Arc<Renderer>, last: LastPose) -> Self {
        Self {
            node,
            renderer,
            last,
            index: 0,
        }
    }
}

impl FrameSource for PlantFrameSource {
    fn next_frame(&mut self, frame: &mut CameraFrame) -> Result<bool, PerceptionError> {
        let (seen, speed_mps, target) = {
            let n = self.node.lock().unwrap_or_else(|e| e.into_inner());
            let p = n.plant();
            let t = p.route_target_ego_m();
            (
                SeenPose {
                    time_ns: p.time_ns(),
                    pose: RenderPose::of(p),
                },
                p.state().speed_mps as f32,
                [t.x, t.y],
            )
        };
        let rig = self.renderer.rig();
        if frame.front.dimensions() != (rig.width_px, rig.height_px) {
            *frame = CameraFrame::blank(rig.width_px, rig.height_px);
        }
        for (view, img) in [
            (View::Front, &mut frame.front),
            (View::Left, &mut frame.left),
            (View::Right, &mut frame.right),
        ] {
            let buf: &mut [u8] = img;
            self.renderer
                .render_view(view, &seen.pose, buf)
                .map_err(|e| PerceptionError::Unsupported {
                    field: "plant camera views",
                    value: e.to_string(),
                    reason: "the frame does not have the renderer's size",
                })?;
        }
        frame.index = self.index;
        frame.speed_mps = speed_mps;
        frame.target_point_m = target;
        self.index += 1;
        *self.last.lock().unwrap_or_else(|e| e.into_inner()) = Some(seen);
        Ok(true)
    }

    fn remaining(&self) -> Option<usize> {
        None
    }
}

/// What perception made of a frame, drawn on a strip.
#[derive(Debug, Clone, PartialEq)]
pub enum Vote {
    /// Waypoints (NEAT ego frame at capture) and the red-light vote.
    Ok {
        /// Predicted waypoints, metres.
        waypoints: Waypoints,
        /// The network voted red.
        red_light: bool,
    },
    /// No usable result (failed, non-finite, exhausted).
    None,
}

impl From<&Perceived> for Vote {
    fn from(p: &Perceived) -> Self {
        match p {
            Perceived::Ok {
                waypoints,
                red_light,
            } => Vote::Ok {
                waypoints: waypoints.clone(),
                red_light: *red_light,
            },
            _ => Vote::None,
        }
    }
}

/// Wraps a perception source: every `every_ns` of plant time it hands the
/// writer the last rendered pose with what perception made of it.
pub struct StripPerception {
    inner: Box<dyn PerceptionSource>,
    last: LastPose,
    writer: ViewSubmitter,
    every_ns: u64,
    next_ns: u64,
}

impl StripPerception {
    /// Strips of `inner`'s results for the poses in `last`, every `every_ns`.
    pub fn new(
        inner: Box<dyn PerceptionSource>,
        last: LastPose,
        writer: ViewSubmitter,
        every_ns: u64,
    ) -> Self {
        Self {
            inner,
            last,
            writer,
            every_ns,
            next_ns: every_ns,
        }
    }
}

impl PerceptionSource for StripPerception {
    fn perceive(&mut self, ego: &EgoState) -> Perceived {
        let out = self.inner.perceive(ego);
        let seen = *self.last.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(seen) = seen.filter(|s| s.time_ns >= self.next_ns) {
            // The next strip is due a period after this one (missed ones are
            // not made up).
            self.next_ns = seen.time_ns.saturating_add(self.every_ns);
            self.writer.submit(ViewJob {
                seen,
                vote: Some(Vote::from(&out)),
            });
        }
        out
    }

    fn last_error(&self) -> Option<&str> {
        self.inner.last_error()
    }
}

#[cfg(test)]
mod tests;
