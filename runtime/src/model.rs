//! The NEAT network as a [`PerceptionSource`]: `neat-perception`'s engine fed
//! by a frame source (recorded drive, synthetic, V4L2 cameras), with
//! the live speed and route target from the bus in place of the frame's
//! recorded ones. Runs on the perception thread (real time) or inside each
//! lockstep tick; it may allocate (tract does), the control task never calls it.

use crate::perception::{EgoState, Perceived, PerceptionSource};
use neat_perception::{CameraFrame, FrameSource, Perception, PerceptionError};

/// The network plus its frame source.
pub struct ModelPerception {
    engine: Perception,
    source: Box<dyn FrameSource + Send>,
    frame: CameraFrame,
    last_error: Option<String>,
    frames: u64,
    errors: u64,
    camera_status: Option<std::sync::Arc<neat_cameras::SharedStatus>>,
}

impl ModelPerception {
    /// Wraps a loaded engine and a frame source.
    pub fn new(engine: Perception, source: Box<dyn FrameSource + Send>) -> Self {
        Self {
            engine,
            source,
            frame: CameraFrame::blank(1, 1),
            last_error: None,
            frames: 0,
            errors: 0,
            camera_status: None,
        }
    }

    /// Publishes the health of the cameras behind the frame source (sent
    /// as `NEAT_CameraStatus`).
    pub fn with_camera_status(
        mut self,
        status: Option<std::sync::Arc<neat_cameras::SharedStatus>>,
    ) -> Self {
        self.camera_status = status;
        self
    }

    /// The engine (configuration, manifest, last raw outputs).
    pub fn engine(&self) -> &Perception {
        &self.engine
    }

    /// The last error message (for a non-real-time log), if any.
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    /// Frames run through the network, and how many of them failed.
    pub fn counts(&self) -> (u64, u64) {
        (self.frames, self.errors)
    }

    /// Starts over on `source` as if just loaded (engine state, counts), without
    /// reloading the network: replaying a drive, or a second lockstep run.
    pub fn restart(&mut self, source: Box<dyn FrameSource + Send>) {
        self.engine.reset();
        self.source = source;
        self.last_error = None;
        self.frames = 0;
        self.errors = 0;
    }

    fn fail(&mut self, message: String) {
        self.errors += 1;
        self.last_error = Some(message);
    }
}

impl PerceptionSource for ModelPerception {
    fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    fn capture_ns(&self) -> Option<u64> {
        self.frame.capture_ns
    }

    fn camera_status(&self) -> Option<std::sync::Arc<neat_cameras::SharedStatus>> {
        self.camera_status.clone()
    }

    fn perceive(&mut self, ego: &EgoState) -> Perceived {
        // A failed read must not leave the previous frame's exposure time.
        self.frame.capture_ns = None;
        match self.source.next_frame(&mut self.frame) {
            Ok(true) => {}
            Ok(false) => return Perceived::Exhausted,
            Err(e) => {
                self.fail(format!("frame source: {e}"));
                return Perceived::Failed;
            }
        }
        self.frames += 1;
        self.frame.speed_mps = ego.speed_mps;
        self.frame.target_point_m = ego.target_m;
        match self.engine.run(&self.frame) {
            Ok(out) => Perceived::Ok {
                waypoints: out.waypoints_m,
                red_light: out.red_light,
            },
            Err(e) => {
                // NaN/inf in the network's outputs (not in its inputs) is its own fault.
                let non_finite = matches!(
                    e,
                    PerceptionError::Decode(neat_models::decode::DecodeError::NonFinite { .. })
                );
                self.fail(e.to_string());
                if non_finite {
                    Perceived::NonFinite
                } else {
                    Perceived::Failed
                }
            }
        }
    }
}

/// Scripted waypoints on a live frame source: every frame is read as for
/// the network (its failures are perception errors, its exposure time the
/// result's capture time), the waypoints come from the script. Camera
/// bring-up and HIL without the network's cost.
pub struct ScriptedOnFrames<F>
where
    F: FnMut(&EgoState) -> Perceived + Send,
{
    source: Box<dyn FrameSource + Send>,
    frame: CameraFrame,
    script: F,
    last_error: Option<String>,
    camera_status: Option<std::sync::Arc<neat_cameras::SharedStatus>>,
}

impl<F> ScriptedOnFrames<F>
where
    F: FnMut(&EgoState) -> Perceived + Send,
{
    /// Wraps a frame source and a script; `camera_status` is the health the
    /// source publishes, if it is a camera set.
    pub fn new(
        source: Box<dyn FrameSource + Send>,
        script: F,
        camera_status: Option<std::sync::Arc<neat_cameras::SharedStatus>>,
    ) -> Self {
        Self {
            source,
            frame: CameraFrame::blank(1, 1),
            script,
            last_error: None,
            camera_status,
        }
    }
}

impl<F> PerceptionSource for ScriptedOnFrames<F>
where
    F: FnMut(&EgoState) -> Perceived + Send,
{
    fn perceive(&mut self, ego: &EgoState) -> Perceived {
        self.frame.capture_ns = None;
        match self.source.next_frame(&mut self.frame) {
            Ok(true) => (self.script)(ego),
            Ok(false) => Perceived::Exhausted,
            Err(e) => {
                self.last_error = Some(format!("frame source: {e}"));
                Perceived::Failed
            }
        }
    }

    fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    fn capture_ns(&self) -> Option<u64> {
        self.frame.capture_ns
    }

    fn camera_status(&self) -> Option<std::sync::Arc<neat_cameras::SharedStatus>> {
        self.camera_status.clone()
    }
}
