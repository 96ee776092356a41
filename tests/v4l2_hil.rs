//! Camera faults at runtime level, in the HIL guest (`tests/vm/run.sh`,
//! three vivid instances): the real-time runtime with its perception on
//! the three vivid capture nodes (`perception.source = "v4l2"`, scripted
//! waypoints: the network is far too slow for an emulated guest), the
//! vehicle on vcan, engaged; then one camera stalls, is removed, or skews
//! its frames, and the vehicle must be in safe stop within the reaction
//! contract, with `NEAT_CameraStatus` naming the camera and its fault.
//!
//! # Reaction time
//!
//! As for the CAN faults (`tests/hil/`): from the instant the runtime can
//! know of the fault to the first safe-stop actuation frame on the bus.
//! The perception task publishes a failed frame set as an error at once,
//! so that instant is the earlier of the first failed result (a removed
//! device, a skewed set, a stall past `cameras.timeout_ms`) and the last
//! good result's exposure time plus `control.max_perception_age_ms` (no new
//! set at all: `perception_stale`).
//!
//! # Injections (vivid's own controls)
//!
//! - stall: "Percentage of Dropped Buffers" 100 on the left camera;
//! - removal: "Disconnect" on the front camera (an unplug until every
//!   handle is closed);
//! - skew: the left camera at 1 frame/s with end-of-frame timestamps,
//!   which vivid puts 0.9 frame periods after the frame starts, so its
//!   exposure times lie 0.9 s from the others' whatever set is taken.
//!
//! The bench stamps frames at the start of exposure (vivid's "Timestamp
//! Source"), as a camera does: vivid's default end-of-frame stamp lies
//! after the buffer is handed out, which the runtime rightly refuses as a
//! clock error.

mod hil;

use hil::*;
use neat_cameras::{CamFaults, CamerasConfig, PixelFormat};
use neat_runtime::config::RuntimeConfig;
use neat_runtime::Faults;
use std::sync::atomic::Ordering;
use std::time::Duration;
use v4l::control::Value;

/// vivid's capture nodes, one per instance (front, left, right).
const CAPTURE: [&str; 3] = ["/dev/video0", "/dev/video2", "/dev/video4"];

/// The bench's cameras, with a stall limit of `timeout_ms`.
fn cameras(timeout_ms: u32) -> CamerasConfig {
    CamerasConfig {
        front: CAPTURE[0].into(),
        left: CAPTURE[1].into(),
        right: CAPTURE[2].into(),
        format: PixelFormat::Rgb24,
        // A small sensor: the fit to 400x300 stays cheap under emulation.
        width_px: 320,
        height_px: 180,
        rate_hz: 20,
        // The three instances free-run: after the source's re-grabs their
        // frames lie within one frame period (40 ms) of each other.
        max_skew_ms: 200.0,
        timeout_ms,
        ok_to_recover: 2,
        buffers: 4,
    }
}

/// The default stall limit (`cameras.timeout_ms`, 500 ms).
fn cameras_default() -> CamerasConfig {
    cameras(CamerasConfig::default().timeout_ms)
}

/// A stall limit above the injected 1 s frame period, so that the slow
/// camera is a skew, not a stall.
fn cameras_slow_ok() -> CamerasConfig {
    cameras(1500)
}

fn drop_all(dev: &str) {
    set_control(dev, "Percentage of Dropped Buffers", Value::Integer(100));
}

fn drop_none(dev: &str) {
    set_control(dev, "Percentage of Dropped Buffers", Value::Integer(0));
}

fn disconnect(dev: &str) {
    set_control(dev, "Disconnect", Value::None);
}

fn nothing(_: &str) {}

fn slow_end_of_frame(dev: &str) {
    set_control(dev, "Timestamp Source", Value::Integer(0));
    set_rate(dev, 1);
}

fn normal_rate(dev: &str) {
    set_rate(dev, 20);
}

/// One camera fault: how it is made, and what the runtime must show.
struct CameraCase {
    name: &'static str,
    cameras: fn() -> CamerasConfig,
    /// 0 front, 1 left, 2 right.
    camera: usize,
    inject: fn(&str),
    /// Undoes `inject` after the run (the next test finds vivid as it was).
    restore: fn(&str),
    /// The bit `NEAT_CameraStatus` must show for `camera`.
    bit: CamFaults,
    /// The reaction bound, µs.
    bound_us: u64,
}

const STALL: CameraCase = CameraCase {
    name: "camera stalls",
    cameras: cameras_default,
    camera: 1,
    inject: drop_all,
    restore: drop_none,
    bit: CamFaults::STALLED,
    bound_us: CONTRACT_US,
};

const REMOVED: CameraCase = CameraCase {
    name: "camera removed",
    cameras: cameras_default,
    camera: 0,
    inject: disconnect,
    restore: nothing,
    bit: CamFaults::GONE,
    bound_us: CONTRACT_US,
};

const SKEW: CameraCase = CameraCase {
    name: "camera skew",
    cameras: cameras_slow_ok,
    camera: 1,
    inject: slow_end_of_frame,
    restore: normal_rate,
    bit: CamFaults::SKEW,
    bound_us: CONTRACT_US,
};

/// Puts vivid back as the guest loads it (end-of-frame stamps, no injected
/// fault) when dropped, also while unwinding.
struct Restore(&'static CameraCase);

impl Drop for Restore {
    fn drop(&mut self) {
        let case = self.0;
        let _ = std::panic::catch_unwind(|| {
            (case.restore)(CAPTURE[case.camera]);
            for dev in CAPTURE {
                set_control(dev, "Timestamp Source", Value::Integer(0));
            }
        });
    }
}

/// Engages on the cameras, injects `case`'s fault, and checks the safe
/// stop, its reaction and the camera status frame.
fn camera_fault(case: &'static CameraCase) {
    let name = case.name;
    for dev in CAPTURE {
        set_control(dev, "Timestamp Source", Value::Integer(1));
    }
    let _restore = Restore(case);
    let o = run_scenario(
        Setup {
            cameras: Some(case.cameras),
            ..Setup::new(name, "straight:300", FAULT_RUN_TICKS)
        },
        move |c| {
            c.engage(3.0);
            c.hold(Duration::from_millis(300));
            c.perception.armed.store(true, Ordering::SeqCst);
            c.mark("fault");
            (case.inject)(CAPTURE[case.camera]);
            c.hold(Duration::from_millis(1500));
            assert!(
                !c.done.load(Ordering::SeqCst),
                "{name}: the run ended less than 1.5 s after the fault (guest too slow?)"
            );
        },
    );
    // Exposure to actuation: the results the vehicle drove on were stamped
    // by the cameras, and the run summary holds their age.
    assert!(
        o.perc_exposures >= 20,
        "{name}: {} results stamped with an exposure time",
        o.perc_exposures
    );
    let s = o.summary.as_ref().expect("in-process run summary");
    let [_, p50, p99, _, max] = s.perception_age.percentiles();
    report(&format!(
        "{name}: {} results on exposure times; perception age ms p50 {:.1} p99 {:.1} max {:.1} ({} ticks)",
        o.perc_exposures,
        p50 as f64 / 1e6,
        p99 as f64 / 1e6,
        max as f64 / 1e6,
        s.perception_age.count()
    ));
    assert!(s.perception_age.count() > 0, "{name}: no perception age");
    // Every tick that drove on a camera result measured its age from that
    // set's exposure: tick time minus age is the exposure, to the ns.
    let exposure: std::collections::HashMap<u64, u64> =
        o.perc_exposure_log.iter().copied().collect();
    let mut checked = 0;
    for r in &o.telemetry {
        if let Some(&e) = exposure.get(&r.perception_seq) {
            if r.perception_age_ns > 0 {
                assert_eq!(
                    r.woke_ns - r.perception_age_ns,
                    e,
                    "{name}: tick at {} ns: perception age {} ns not from the exposure {e} ns of result {}",
                    r.woke_ns,
                    r.perception_age_ns,
                    r.perception_seq
                );
                checked += 1;
            }
        }
    }
    assert!(checked >= 20, "{name}: {checked} ticks on camera results");

    assert!(
        o.perc_first_bad_ns > 0,
        "{name}: no failed frame set after the injection"
    );
    let max_age_ns = RuntimeConfig::default()
        .control_params()
        .max_perception_age_ns;
    let stale_ns = o.perc_last_good_capture_ns + max_age_ns;
    let (detect_ns, fault, how) = if o.perc_first_bad_ns <= stale_ns {
        (o.perc_first_bad_ns, Faults::PERCEPTION_ERROR, "failed set")
    } else {
        (
            stale_ns,
            Faults::PERCEPTION_STALE,
            "last exposure + max age",
        )
    };
    report(&format!(
        "{name}: detectable at the {how}; first failed set {:.1} ms after the last good exposure",
        o.perc_first_bad_ns
            .saturating_sub(o.perc_last_good_capture_ns) as f64
            / 1e6
    ));
    // The first tick after the injection that saw any fault, and why.
    let injected_ns = o.marks["fault"].0;
    if let Some(r) = o
        .telemetry
        .iter()
        .find(|r| r.woke_ns > injected_ns && r.faults != Faults::NONE)
    {
        report(&format!(
            "{name}: first faulted tick {:.1} ms after the injection ({:+.1} ms from detectable): {}, perception result {:.1} ms old",
            (r.woke_ns - injected_ns) as f64 / 1e6,
            (r.woke_ns as f64 - detect_ns as f64) / 1e6,
            r.faults,
            r.perception_age_ns as f64 / 1e6
        ));
    }
    let reaction = o.check_fault(name, o.to_bus_us(detect_ns), fault);
    assert!(
        reaction <= case.bound_us,
        "{name}: reaction {reaction} us over {} us",
        case.bound_us
    );
    o.check_camera_named(name, o.mark_us("fault"), case.camera, case.bit.bits());
}

#[test]
#[ignore = "needs vivid and vcan: tests/vm/run.sh"]
fn v4l2_runtime_camera_stalls_safe_stop() {
    camera_fault(&STALL);
}

#[test]
#[ignore = "needs vivid and vcan: tests/vm/run.sh"]
fn v4l2_runtime_camera_removed_safe_stop() {
    camera_fault(&REMOVED);
}

#[test]
#[ignore = "needs vivid and vcan: tests/vm/run.sh"]
fn v4l2_runtime_camera_skew_safe_stop() {
    camera_fault(&SKEW);
}

/// vivid's output nodes, paired with [`CAPTURE`].
const OUTPUT: [&str; 3] = ["/dev/video1", "/dev/video3", "/dev/video5"];

/// `neat-rt plant --v4l2-out` writes its three rendered views into vivid's
/// output nodes; looped into the capture nodes, the runtime's camera source
/// (`V4l2Source`) captures each of them byte for byte as the renderer draws
/// that pose (the vehicle stands at the route's start: no runtime drives
/// it), with CLOCK_MONOTONIC kernel timestamps close to now.
#[test]
#[ignore = "needs vivid and vcan: tests/vm/run.sh"]
fn v4l2_plant_views_looped_into_the_cameras() {
    use neat_plant::render::CameraRig;
    use neat_plant::{Plant, PlantConfig, Renderer, Route, VehicleParams, View};
    let name = "plant views looped";
    let pairs: Vec<_> = CAPTURE.into_iter().zip(OUTPUT).collect();
    let (_loop, (w, h)) = HdmiLoop::start(&pairs);
    let iface = std::env::var("NEAT_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into());
    let route = "straight:100";
    let mut plant_cmd = std::process::Command::new(env!("CARGO_BIN_EXE_neat-rt"));
    plant_cmd
        .args([
            "plant",
            "--iface",
            &iface,
            "--route",
            route,
            "--report-s",
            "0",
        ])
        .args(["--duration-s", "60", "--v4l2-size", &format!("{w}x{h}")])
        .arg("--v4l2-out")
        .arg(OUTPUT.join(","))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let mut child = plant_cmd.spawn().expect("start neat-rt plant");
    // Ends the child if this test fails before it stops it.
    struct KillOnFail(u32);
    impl Drop for KillOnFail {
        fn drop(&mut self) {
            let _ = std::process::Command::new("kill")
                .args(["-KILL", &self.0.to_string()])
                .status();
        }
    }
    let guard = KillOnFail(child.id());
    let params = VehicleParams::default();
    let plant = Plant::new(
        params,
        PlantConfig::default(),
        Route::parse_spec(route).unwrap(),
        None,
    )
    .unwrap();
    let rig = CameraRig {
        width_px: w,
        height_px: h,
        ..CameraRig::neat(&params)
    };
    let renderer = Renderer::new(plant.route(), None, rig).unwrap();
    let mut want = neat_plant::CameraViews::new(w, h);
    renderer.render_plant(&plant, &mut want).unwrap();
    let cfg = CamerasConfig {
        width_px: w,
        height_px: h,
        max_skew_ms: 1000.0,
        timeout_ms: 5000,
        ok_to_recover: 1,
        ..cameras(5000)
    };
    // The child opens the output nodes after its start; until it streams,
    // the capture nodes show vivid's own picture.
    std::thread::sleep(Duration::from_millis(500));
    let mut cams = neat_cameras::V4l2Source::open(&cfg, true).unwrap();
    let t0 = std::time::Instant::now();
    let mut matched = [false; 3];
    let mut sets = 0;
    while matched.iter().any(|m| !m) {
        if let Some(st) = child.try_wait().unwrap() {
            let mut err = String::new();
            use std::io::Read;
            let _ = child.stderr.take().unwrap().read_to_string(&mut err);
            panic!("{name}: neat-rt plant ended ({st}): {err}");
        }
        assert!(
            t0.elapsed() < Duration::from_secs(40),
            "{name}: views never captured unchanged after {sets} sets: {matched:?}"
        );
        let before = neat_runtime::rt::monotonic_ns();
        let Ok(set) = cams.grab_set() else { continue };
        sets += 1;
        let after = neat_runtime::rt::monotonic_ns();
        for (i, view) in View::ALL.into_iter().enumerate() {
            assert!(
                set.ts_ns[i] + 2_000_000_000 > before && set.ts_ns[i] < after + 1_000_000_000,
                "{name}: camera {i} exposure {} ns not near now {before}",
                set.ts_ns[i]
            );
            if cams.sensor_images()[i].as_raw().as_slice() == want.view(view) {
                matched[i] = true;
            }
        }
    }
    report(&format!(
        "{name}: the three {w}x{h} views captured unchanged after {sets} sets, {:.1} s",
        t0.elapsed().as_secs_f64()
    ));
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let out = child.wait_with_output().expect("neat-rt plant output");
    std::mem::forget(guard);
    let summary = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{name}: plant exit {}", out.status);
    let v: serde_json::Value = serde_json::from_str(summary.trim()).expect("plant summary JSON");
    let written = v["v4l2_frames_written"].as_u64().unwrap_or(0);
    report(&format!("{name}: plant wrote {written} frame sets"));
    assert!(written > 0, "{name}: {summary}");
}
