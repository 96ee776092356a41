//! The camera source on real V4L2 devices: the kernel's `vivid` driver with
//! three instances, each one capture and one output node (`/dev/video0` +
//! `/dev/video1`, `/dev/video2` + `3`, `/dev/video4` + `5`), as the HIL
//! guest loads it (`tests/vm/run.sh`). Faults are made with vivid's own
//! error-injection controls: "Percentage of Dropped Buffers" (a stall) and
//! "Disconnect" (the device goes away).

use neat_cameras::{CamFaults, CameraError, CamerasConfig, OutputNode, PixelFormat, V4l2Source};
use neat_perception::{CameraFrame, FrameSource};
use v4l::control::{Control, Value};
use v4l::Device;

const CAPTURE: [&str; 3] = ["/dev/video0", "/dev/video2", "/dev/video4"];
const OUTPUT: [&str; 3] = ["/dev/video1", "/dev/video3", "/dev/video5"];

fn config() -> CamerasConfig {
    CamerasConfig {
        front: CAPTURE[0].into(),
        left: CAPTURE[1].into(),
        right: CAPTURE[2].into(),
        format: PixelFormat::Rgb24,
        width_px: 320,
        height_px: 180,
        rate_hz: 20,
        // Three independent vivid instances are not synchronised: their
        // frames lie up to one frame period apart.
        max_skew_ms: 1000.0,
        timeout_ms: 2000,
        ok_to_recover: 2,
        buffers: 4,
    }
}

fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer; CLOCK_MONOTONIC exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sets a vivid control found by its name.
fn set_control(device: &str, name: &str, value: Value) {
    let dev = Device::with_path(device).unwrap();
    let desc = dev
        .query_controls()
        .unwrap()
        .into_iter()
        .find(|d| d.name == name)
        .unwrap_or_else(|| panic!("{device} has no control {name:?}"));
    dev.set_control(Control { id: desc.id, value })
        .unwrap_or_else(|e| panic!("{device}: setting {name:?}: {e}"));
}

#[test]
#[ignore = "needs vivid: tests/vm/run.sh"]
fn v4l2_frames_flow_with_kernel_timestamps() {
    let mut cams = V4l2Source::open(&config(), true).unwrap();
    let mut frame = CameraFrame::blank(400, 300);
    let mut last = [0u64; 3];
    for k in 0..5 {
        let before = now_ns();
        let set = cams.grab_set().unwrap();
        let after = now_ns();
        for (i, &ts) in set.ts_ns.iter().enumerate() {
            assert!(
                ts > last[i],
                "set {k} camera {i}: {ts} not after {}",
                last[i]
            );
            // vivid stamps a frame with its nominal time, which under an
            // emulated CPU can lie a little after the dequeue.
            assert!(
                ts <= after + 500_000_000,
                "set {k} camera {i}: exposure {ts} far after now {after}"
            );
            // Newest-frame policy: never more than a few frame periods old.
            assert!(
                before.saturating_sub(ts) < 1_000_000_000,
                "set {k} camera {i}: exposure {} ms before the grab",
                before.saturating_sub(ts) / 1_000_000
            );
            last[i] = ts;
        }
    }
    assert!(cams.next_frame(&mut frame).unwrap());
    // The frame's capture time is the oldest exposure of its set.
    let capture = frame.capture_ns.unwrap();
    assert!(capture > last.iter().copied().min().unwrap() && capture <= now_ns());
    assert_eq!(frame.front.dimensions(), (400, 300));
    assert_eq!(cams.sizes_px()[0], Some((320, 180)));
    // Older queued buffers are dropped and counted: sleep past several frames.
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let set = cams.grab_set().unwrap();
    assert!(set.dropped.iter().any(|&d| d > 0), "{set:?}");
    assert!(cams.status().snapshot().dropped > 0);
}

#[test]
#[ignore = "needs vivid: tests/vm/run.sh"]
fn v4l2_skew_beyond_the_limit_is_a_fault_of_the_farthest_camera() {
    let cfg = CamerasConfig {
        max_skew_ms: 0.001,
        ..config()
    };
    let mut cams = V4l2Source::open(&cfg, true).unwrap();
    let e = cams.grab_set().unwrap_err();
    let CameraError::Skew {
        camera, skew_ms, ..
    } = e
    else {
        panic!("{e}")
    };
    assert!(skew_ms > 0.001, "{skew_ms}");
    let i = ["front", "left", "right"]
        .iter()
        .position(|c| *c == camera)
        .unwrap();
    assert!(cams.health().faults()[i].contains(CamFaults::SKEW));
    assert_eq!(cams.health().counts()[i][2], 1);
    assert!(cams.status().snapshot().skew_01ms > 0);
}

#[test]
#[ignore = "needs vivid: tests/vm/run.sh"]
fn v4l2_a_stalled_camera_is_a_fault_and_recovers_after_good_sets() {
    let cfg = CamerasConfig {
        timeout_ms: 600,
        ..config()
    };
    let mut cams = V4l2Source::open(&cfg, true).unwrap();
    cams.grab_set().unwrap();
    set_control(
        CAPTURE[1],
        "Percentage of Dropped Buffers",
        Value::Integer(100),
    );
    let t0 = now_ns();
    let e = loop {
        match cams.grab_set() {
            Err(e) => break e,
            // Buffers already filled before the control took effect.
            Ok(_) => assert!(now_ns() - t0 < 5_000_000_000, "no stall"),
        }
    };
    set_control(
        CAPTURE[1],
        "Percentage of Dropped Buffers",
        Value::Integer(0),
    );
    assert!(
        matches!(e, CameraError::Stalled { camera: "left", .. }),
        "{e}"
    );
    assert!(cams.health().faults()[1].contains(CamFaults::STALLED));
    assert_eq!(cams.health().counts()[1][1], 1);
    // Back (reopened): ok_to_recover (2) good sets before one is used.
    assert_recovers(&mut cams, 1);
}

/// Grabs until a set is used again (at most 10 s): at least one good set
/// must have been held back first (`Recovering`), and every bit cleared.
fn assert_recovers(cams: &mut V4l2Source, camera: usize) {
    let t0 = now_ns();
    let mut held_back = 0;
    loop {
        match cams.grab_set() {
            Ok(_) => break,
            Err(CameraError::Recovering { good, needed }) => {
                assert_eq!((good, needed), (1, 2));
                held_back += 1;
            }
            Err(e) => {
                assert!(now_ns() - t0 < 10_000_000_000, "never back: {e}");
                let f = cams.health().faults()[camera];
                assert!(f.contains(CamFaults::RECOVERING), "{f:?}");
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        }
    }
    assert_eq!(held_back, 1);
    assert!(cams.health().faults().iter().all(|f| f.is_empty()));
}

#[test]
#[ignore = "needs vivid: tests/vm/run.sh"]
fn v4l2_output_frames_are_captured_unchanged() {
    // vivid loops an output into the capture node of its instance when both
    // are HDMI (input 3, output 1) with the same format and size.
    let (cap, out) = (CAPTURE[2], OUTPUT[2]);
    for (dev, ioctl, index) in [
        (cap, v4l::v4l2::vidioc::VIDIOC_S_INPUT, 3i32),
        (out, v4l::v4l2::vidioc::VIDIOC_S_OUTPUT, 1i32),
    ] {
        let d = Device::with_path(dev).unwrap();
        let mut i = index;
        // SAFETY: VIDIOC_S_INPUT / S_OUTPUT take a pointer to an int.
        unsafe { v4l::v4l2::ioctl(d.handle().fd(), ioctl, &mut i as *mut i32 as *mut _) }
            .unwrap_or_else(|e| panic!("{dev}: select HDMI: {e}"));
    }
    // The instance goes back to its webcam input for the tests after this (dropped last).
    struct Restore(&'static str, &'static str);
    impl Drop for Restore {
        fn drop(&mut self) {
            // Best effort, never a panic (this may run while unwinding).
            let _ = std::panic::catch_unwind(|| {
                set_control(self.0, "Loop Video", Value::Boolean(false))
            });
            for (dev, ioctl) in [
                (self.0, v4l::v4l2::vidioc::VIDIOC_S_INPUT),
                (self.1, v4l::v4l2::vidioc::VIDIOC_S_OUTPUT),
            ] {
                let Ok(d) = Device::with_path(dev) else {
                    continue;
                };
                let mut i = 0i32;
                // SAFETY: VIDIOC_S_INPUT / S_OUTPUT take a pointer to an int.
                let _ = unsafe {
                    v4l::v4l2::ioctl(d.handle().fd(), ioctl, &mut i as *mut i32 as *mut _)
                };
            }
        }
    }
    let _restore = Restore(cap, out);
    let fmt = {
        use v4l::video::Capture;
        Device::with_path(cap).unwrap().format().unwrap()
    };
    let (w, h) = (fmt.width, fmt.height);
    let mut node = OutputNode::open(out, w, h).unwrap();
    set_control(cap, "Loop Video", Value::Boolean(true));
    // No on-screen text over the looped picture.
    set_control(cap, "OSD Text Mode", Value::Integer(2));
    let cfg = CamerasConfig {
        right: cap.into(),
        width_px: w,
        height_px: h,
        ..config()
    };
    // A known pattern: a colour per 16-px band, changing with the frame.
    let pattern = |k: u32| {
        image::RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([
                ((x / 16 * 37 + k) % 256) as u8,
                ((y / 16 * 59) % 256) as u8,
                200,
            ])
        })
    };
    let mut cams = V4l2Source::open(&cfg, true).unwrap();
    let mut matched = false;
    for k in 0..40 {
        node.write(&pattern(0)).unwrap();
        if k < 4 {
            continue;
        }
        cams.grab_set().unwrap();
        let got = cams.sensor_images()[2];
        if got == &pattern(0) {
            matched = true;
            break;
        }
    }
    let got = cams.sensor_images()[2];
    let want = pattern(0);
    assert!(
        matched,
        "the looped frame never equalled the written pattern: {w}x{h}, got {:?} {:?} {:?}, want {:?} {:?} {:?}",
        got.get_pixel(0, 0),
        got.get_pixel(40, 40),
        got.get_pixel(w / 2, h / 2),
        want.get_pixel(0, 0),
        want.get_pixel(40, 40),
        want.get_pixel(w / 2, h / 2)
    );
}

#[test]
#[ignore = "needs vivid: tests/vm/run.sh"]
fn v4l2_a_removed_camera_is_gone_and_used_again_after_good_sets() {
    // vivid's "Disconnect" acts as an unplug until every open handle of the
    // node is closed: the source closes it, reopens it, and uses it again.
    let mut cams = V4l2Source::open(&config(), true).unwrap();
    cams.grab_set().unwrap();
    set_control(CAPTURE[0], "Disconnect", Value::None);
    let e = cams.grab_set().unwrap_err();
    assert!(
        matches!(
            e,
            CameraError::Gone {
                camera: "front",
                ..
            } | CameraError::Io {
                camera: "front",
                ..
            }
        ),
        "{e}"
    );
    let f = cams.health().faults()[0];
    assert!(f.contains(CamFaults::GONE | CamFaults::RECOVERING), "{f:?}");
    assert_eq!(cams.health().counts()[0][4], 1);
    assert_recovers(&mut cams, 0);
}
