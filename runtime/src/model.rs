//! The NEAT network as a [`PerceptionSource`]: `neat-perception`'s engine fed
//! by a frame source (recorded drive, synthetic, V4L2 cameras), with
//! the live speed and route target from the bus in place of the frame's
//! recorded ones. Runs on the perception thread (real time) or inside each
//! lockstep tick; it may allocate (tract does), the control task never calls it.
//!
//! [`OnFrames`] reads the frames for both uses of a frame source: the
//! network ([`ModelPerception`]) and scripted waypoints on live frames
//! ([`ScriptedOnFrames`]).

use crate::perception::{EgoState, Perceived, PerceptionSource};
use neat_perception::{CameraFrame, FrameSource, Perception, PerceptionError};
use std::sync::Arc;

/// What an [`OnFrames`] source does with each frame it has read.
pub trait FrameStep: Send {
    /// The result for `frame`; a failure as the result to publish and the
    /// message for the log.
    fn step(
        &mut self,
        frame: &mut CameraFrame,
        ego: &EgoState,
    ) -> Result<Perceived, (Perceived, String)>;
}

/// The network as a [`FrameStep`]: the frame's speed and route target
/// replaced by the live ones, then inference.
pub struct Network(Perception);

impl FrameStep for Network {
    fn step(
        &mut self,
        frame: &mut CameraFrame,
        ego: &EgoState,
    ) -> Result<Perceived, (Perceived, String)> {
        frame.speed_mps = ego.speed_mps;
        frame.target_point_m = ego.target_m;
        match self.0.run(frame) {
            Ok(out) => Ok(Perceived::Ok {
                waypoints: out.waypoints_m,
                red_light: out.red_light,
            }),
            Err(e) => {
                // NaN/inf in the network's outputs (not in its inputs) is its own fault.
                let non_finite = matches!(
                    e,
                    PerceptionError::Decode(neat_models::decode::DecodeError::NonFinite { .. })
                );
                let result = if non_finite {
                    Perceived::NonFinite
                } else {
                    Perceived::Failed
                };
                Err((result, e.to_string()))
            }
        }
    }
}

/// A script as a [`FrameStep`]: the frame is read (its failures and its
/// exposure time count), the waypoints come from the script.
pub struct Script<F>(F);

impl<F: FnMut(&EgoState) -> Perceived + Send> FrameStep for Script<F> {
    fn step(
        &mut self,
        _: &mut CameraFrame,
        ego: &EgoState,
    ) -> Result<Perceived, (Perceived, String)> {
        Ok((self.0)(ego))
    }
}

/// A frame source and what runs on each of its frames. A failed read is a
/// perception error (and leaves no exposure time behind), an exhausted
/// source ends perception; the frame's exposure time is the result's
/// capture time.
pub struct OnFrames<S> {
    step: S,
    source: Box<dyn FrameSource + Send>,
    frame: CameraFrame,
    last_error: Option<String>,
    frames: u64,
    errors: u64,
    camera_status: Option<Arc<neat_cameras::SharedStatus>>,
}

/// The network plus its frame source.
pub type ModelPerception = OnFrames<Network>;

/// Scripted waypoints on a live frame source: every frame is read as for
/// the network (its failures are perception errors, its exposure time the
/// result's capture time), the waypoints come from the script. Camera
/// bring-up and HIL without the network's cost.
pub type ScriptedOnFrames<F> = OnFrames<Script<F>>;

impl<S: FrameStep> OnFrames<S> {
    fn with_step(step: S, source: Box<dyn FrameSource + Send>) -> Self {
        Self {
            step,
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
    pub fn with_camera_status(mut self, status: Option<Arc<neat_cameras::SharedStatus>>) -> Self {
        self.camera_status = status;
        self
    }

    /// The last error message (for a non-real-time log), if any.
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    /// Frames read and stepped, and how many of them failed.
    pub fn counts(&self) -> (u64, u64) {
        (self.frames, self.errors)
    }

    fn fail(&mut self, message: String) {
        self.errors += 1;
        self.last_error = Some(message);
    }
}

impl ModelPerception {
    /// Wraps a loaded engine and a frame source.
    pub fn new(engine: Perception, source: Box<dyn FrameSource + Send>) -> Self {
        Self::with_step(Network(engine), source)
    }

    /// The engine (configuration, manifest, last raw outputs).
    pub fn engine(&self) -> &Perception {
        &self.step.0
    }

    /// Starts over on `source` as if just loaded (engine state, counts), without
    /// reloading the network: replaying a drive, or a second lockstep run.
    pub fn restart(&mut self, source: Box<dyn FrameSource + Send>) {
        self.step.0.reset();
        self.source = source;
        self.last_error = None;
        self.frames = 0;
        self.errors = 0;
    }
}

impl<F: FnMut(&EgoState) -> Perceived + Send> ScriptedOnFrames<F> {
    /// Wraps a frame source and a script; `camera_status` is the health the
    /// source publishes, if it is a camera set.
    pub fn new(
        source: Box<dyn FrameSource + Send>,
        script: F,
        camera_status: Option<Arc<neat_cameras::SharedStatus>>,
    ) -> Self {
        Self::with_step(Script(script), source).with_camera_status(camera_status)
    }
}

impl<S: FrameStep> PerceptionSource for OnFrames<S> {
    fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    fn capture_ns(&self) -> Option<u64> {
        self.frame.capture_ns
    }

    fn camera_status(&self) -> Option<Arc<neat_cameras::SharedStatus>> {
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
        match self.step.step(&mut self.frame, ego) {
            Ok(result) => result,
            Err((result, message)) => {
                self.fail(message);
                result
            }
        }
    }
}
