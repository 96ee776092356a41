//! The cameras side of a bench: the runtime's perception on V4L2 frame sets
//! with scripted results ([`CameraScript`]), vivid's controls for the
//! injections and the loop-back, and the camera status frames on the bus.

use super::*;
use neat_cameras::{CamerasConfig, SharedStatus, V4l2Source};
use neat_can::camera_status::CameraStatus;
use v4l::control::{Control, Value};
use v4l::Device;

/// Scripted results on the cameras' frame sets: each call takes one frame
/// set (`V4l2Source::grab_set`: newest frames, skew limit, per-camera
/// faults, reopening, recovery, the health sent as `NEAT_CameraStatus`) and
/// answers with the script, stamped with the set's oldest exposure time; a
/// failed set is a perception error. The sets are not fitted to the
/// network's 400x300 (no network reads them): under an emulated CPU the
/// fit alone would outlast the perception age limit.
///
/// Recorded in the [`PerceptionCtl`]: the exposure time of every good
/// result and, once `armed`, the instant the first failed set was returned
/// (the perception task publishes it at once), with the last good exposure
/// before it.
pub struct CameraScript<F> {
    cams: V4l2Source,
    status: Arc<SharedStatus>,
    script: F,
    ctl: Arc<PerceptionCtl>,
    capture_ns: Option<u64>,
    last_error: Option<String>,
    /// Calls so far: the sequence number the perception task gives this
    /// call's result (one result per call).
    calls: u64,
}

impl<F: FnMut(&EgoState) -> Perceived + Send> PerceptionSource for CameraScript<F> {
    fn perceive(&mut self, ego: &EgoState) -> Perceived {
        self.capture_ns = None;
        self.calls += 1;
        match self.cams.grab_set() {
            Ok(set) => {
                let exposure_ns = set.ts_ns.iter().copied().min().unwrap_or(ego.now_ns);
                self.capture_ns = Some(exposure_ns);
                let r = (self.script)(ego);
                if matches!(r, Perceived::Ok { .. }) {
                    self.ctl
                        .last_good_capture_ns
                        .store(exposure_ns, Ordering::SeqCst);
                    self.ctl.exposures.fetch_add(1, Ordering::SeqCst);
                    self.ctl
                        .exposure_log
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .push((self.calls, exposure_ns));
                }
                r
            }
            Err(e) => {
                if self.ctl.armed.load(Ordering::SeqCst) {
                    self.ctl.note_first_bad();
                }
                self.last_error = Some(e.to_string());
                Perceived::Failed
            }
        }
    }

    fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    fn capture_ns(&self) -> Option<u64> {
        self.capture_ns
    }

    fn camera_status(&self) -> Option<Arc<SharedStatus>> {
        Some(self.status.clone())
    }
}

/// [`CameraScript`] on `cfg`'s cameras with the plant's scripted results.
/// A camera that cannot be opened is a counted fault (the runtime's rule).
pub fn camera_perception(
    cfg: &CamerasConfig,
    snapshot: Arc<Mutex<Snapshot>>,
    ctl: Arc<PerceptionCtl>,
) -> CameraScript<impl FnMut(&EgoState) -> Perceived + Send> {
    let cams = V4l2Source::open(cfg, false).expect("open the cameras");
    CameraScript {
        status: cams.status(),
        cams,
        script: scripted_results(snapshot, ctl.clone()),
        ctl,
        capture_ns: None,
        last_error: None,
        calls: 0,
    }
}

/// Sets a vivid control found by its name.
pub fn set_control(device: &str, name: &str, value: Value) {
    let dev = Device::with_path(device).unwrap_or_else(|e| panic!("open {device}: {e}"));
    let desc = dev
        .query_controls()
        .unwrap_or_else(|e| panic!("{device}: query controls: {e}"))
        .into_iter()
        .find(|d| d.name == name)
        .unwrap_or_else(|| panic!("{device} has no control {name:?}"));
    dev.set_control(Control { id: desc.id, value })
        .unwrap_or_else(|e| panic!("{device}: setting {name:?}: {e}"));
}

/// Asks `device` for `fps` frames per second (VIDIOC_S_PARM; vivid takes
/// it while another handle streams).
pub fn set_rate(device: &str, fps: u32) {
    use v4l::video::Capture;
    let dev = Device::with_path(device).unwrap_or_else(|e| panic!("open {device}: {e}"));
    dev.set_params(&v4l::video::capture::Parameters::with_fps(fps))
        .unwrap_or_else(|e| panic!("{device}: VIDIOC_S_PARM {fps} fps: {e}"));
}

impl Outcome {
    /// The camera status frames of a run: (bus time, message).
    pub fn camera_statuses(&self) -> Vec<(u64, CameraStatus)> {
        self.log
            .with_id(neat_can::spec::CAMERA_STATUS.id)
            .filter_map(|f| Some((f.t_us, neat_can::decode::<CameraStatus>(&f.frame).ok()?.0)))
            .collect()
    }

    /// Asserts that a camera status frame after `from_us` names `bit` for
    /// `camera` (0 front, 1 left, 2 right) and none before `from_us` does;
    /// reports how long after `from_us` it came.
    pub fn check_camera_named(&self, what: &str, from_us: u64, camera: usize, bit: u8) -> u64 {
        let st = self.camera_statuses();
        assert!(
            !st.is_empty(),
            "{what}: no camera status frame (0x320) on the bus"
        );
        let engaged = self.mark_us("engaged");
        assert!(
            st.iter()
                .filter(|(t, _)| *t >= engaged && *t < from_us)
                .all(|(_, s)| s.faults == [0; 3]),
            "{what}: a camera fault before the injection"
        );
        let (t, s) = st
            .iter()
            .find(|(t, s)| *t >= from_us && s.faults[camera] & bit != 0)
            .unwrap_or_else(|| {
                panic!(
                    "{what}: no camera status naming camera {} bit {bit:#04x}; last {:?}",
                    neat_cameras::CAMERAS[camera],
                    st.last()
                )
            });
        let name = neat_cameras::CamFaults::from_bits_retain(s.faults[camera]).to_string();
        report(&format!(
            "{what}: camera status names {} {name} {:.1} ms after the injection (skew {:.1} ms, dropped {})",
            neat_cameras::CAMERAS[camera],
            (t - from_us) as f64 / 1e3,
            f64::from(s.skew_01ms) / 10.0,
            s.dropped_frames
        ));
        t - from_us
    }
}

/// vivid's loop-back of each instance's output node into its capture node:
/// both switched to HDMI (capture input 3, output 1), "Loop Video" on, no
/// on-screen text. Dropping it switches every instance back to its webcam
/// input, best effort (also while unwinding).
pub struct HdmiLoop {
    pairs: Vec<(&'static str, &'static str)>,
}

fn select(device: &str, ioctl: v4l::v4l2::vidioc::_IOC_TYPE, index: i32) -> std::io::Result<()> {
    let d = Device::with_path(device)?;
    let mut i = index;
    // SAFETY: VIDIOC_S_INPUT / VIDIOC_S_OUTPUT take a pointer to an int.
    unsafe { v4l::v4l2::ioctl(d.handle().fd(), ioctl, (&mut i as *mut i32).cast()) }
}

/// `VIDIOC_S_DV_TIMINGS`: `_IOWR('V', 87, struct v4l2_dv_timings)`, a
/// packed struct of 132 bytes (not among the `v4l` crate's requests).
const VIDIOC_S_DV_TIMINGS: v4l::v4l2::vidioc::_IOC_TYPE = 0xC084_5657;

/// Sets the DMT 640x480p60 timings (pixel clock 25.175 MHz, porches and
/// syncs of the standard) on the selected HDMI input or output of `device`:
/// a third of the pixels of vivid's default 1280x720, so that rendering the
/// views stays short under emulation. A refusal leaves the timings as they
/// were (reported).
fn hdmi_640x480(device: &str) {
    let mut t = [0u8; 132];
    let mut put = |at: usize, v: &[u8]| t[at..at + v.len()].copy_from_slice(v);
    // type V4L2_DV_BT_656_1120 (0); bt: width, height, progressive, no
    // polarities, pixel clock, h front porch / sync / back porch, v ditto,
    // standards V4L2_DV_BT_STD_DMT.
    put(4, &640u32.to_ne_bytes());
    put(8, &480u32.to_ne_bytes());
    put(20, &25_175_000u64.to_ne_bytes());
    for (i, v) in [16u32, 96, 48, 10, 2, 33].into_iter().enumerate() {
        put(28 + 4 * i, &v.to_ne_bytes());
    }
    put(64, &(1u32 << 1).to_ne_bytes());
    let r = Device::with_path(device).and_then(|d| {
        // SAFETY: VIDIOC_S_DV_TIMINGS with a buffer of the struct's size.
        unsafe { v4l::v4l2::ioctl(d.handle().fd(), VIDIOC_S_DV_TIMINGS, t.as_mut_ptr().cast()) }
    });
    if let Err(e) = r {
        report(&format!(
            "{device}: 640x480 HDMI timings refused ({e}); the current ones stay"
        ));
    }
}

impl HdmiLoop {
    /// Loops each `(capture, output)` pair; returns the capture size, px
    /// (the HDMI timings' size, which the output must match).
    pub fn start(pairs: &[(&'static str, &'static str)]) -> (Self, (u32, u32)) {
        let guard = Self {
            pairs: pairs.to_vec(),
        };
        let mut size = (0, 0);
        for &(cap, out) in pairs {
            select(cap, v4l::v4l2::vidioc::VIDIOC_S_INPUT, 3)
                .unwrap_or_else(|e| panic!("{cap}: select the HDMI input: {e}"));
            select(out, v4l::v4l2::vidioc::VIDIOC_S_OUTPUT, 1)
                .unwrap_or_else(|e| panic!("{out}: select the HDMI output: {e}"));
            hdmi_640x480(cap);
            hdmi_640x480(out);
            set_control(cap, "Loop Video", Value::Boolean(true));
            set_control(cap, "OSD Text Mode", Value::Integer(2));
            let fmt = {
                use v4l::video::Capture;
                Device::with_path(cap)
                    .and_then(|d| d.format())
                    .unwrap_or_else(|e| panic!("{cap}: format: {e}"))
            };
            size = (fmt.width, fmt.height);
        }
        (guard, size)
    }
}

impl Drop for HdmiLoop {
    fn drop(&mut self) {
        for &(cap, out) in &self.pairs {
            let _ =
                std::panic::catch_unwind(|| set_control(cap, "Loop Video", Value::Boolean(false)));
            let _ = select(cap, v4l::v4l2::vidioc::VIDIOC_S_INPUT, 0);
            let _ = select(out, v4l::v4l2::vidioc::VIDIOC_S_OUTPUT, 0);
        }
    }
}
