//! The perception source of `[perception]`: the network on synthetic
//! frames, the V4L2 cameras or a recorded drive, or scripted waypoints (on
//! their own or on the cameras' frame sets), and the controller constants
//! that go with it.

use super::StartupError;
use crate::config::RuntimeConfig;
use crate::perception::{EgoState, Perceived, PerceptionSource, ScriptedPerception};
use neat_models::ControllerConfig;

/// Straight-road scripted waypoints: four points ahead spaced for the cruise
/// speed at NEAT's 0.5 s step, red light in a time window after start.
pub fn straight_script(
    cruise_mps: f32,
    red: Option<(f64, f64)>,
    start_ns: u64,
) -> impl FnMut(&EgoState) -> Perceived + Send {
    move |ego| {
        let t_s = ego.now_ns.saturating_sub(start_ns) as f64 * 1e-9;
        let red_light = red.is_some_and(|(a, b)| t_s >= a && t_s < b);
        let mut waypoints = neat_models::Waypoints::new();
        for i in 1..=4 {
            let _ = waypoints.push([0.0, -cruise_mps * 0.5 * i as f32]);
        }
        Perceived::Ok {
            waypoints,
            red_light,
        }
    }
}

/// Builds the configured perception source and the controller constants
/// (the model's, or `perception.neat_config`'s, else the defaults), and
/// refuses constants the controller would have to repair.
pub fn perception_from_config(
    cfg: &RuntimeConfig,
) -> Result<(Box<dyn PerceptionSource>, ControllerConfig), StartupError> {
    let p = &cfg.perception;
    let (src, mut controller) = match p.mode.as_str() {
        "scripted" => (scripted(cfg)?, ControllerConfig::default()),
        _ => network(cfg)?,
    };
    if let Some(path) = &p.neat_config {
        controller = neat_models::NeatConfig::from_file(path)
            .map_err(|source| StartupError::NeatConfig {
                path: path.clone(),
                source,
            })?
            .controller;
    }
    // The control task repairs an invalid configuration rather than fail in
    // the loop; refuse one here, before anything runs, with the field named.
    neat_control::NeatController::try_new(&controller, Default::default())
        .map_err(StartupError::Controller)?;
    Ok((src, controller))
}

/// Scripted waypoints, on the cameras' frame sets with `source = "v4l2"`.
fn scripted(cfg: &RuntimeConfig) -> Result<Box<dyn PerceptionSource>, StartupError> {
    let p = &cfg.perception;
    let red = p.scripted_red_from_s.zip(p.scripted_red_to_s);
    let script = straight_script(p.scripted_speed_mps, red, crate::rt::monotonic_ns());
    #[cfg(feature = "model")]
    if p.source == "v4l2" {
        // Camera bring-up: the cameras are read and supervised, the
        // waypoints scripted.
        let cams = open_cameras(cfg)?;
        let status = Some(cams.status());
        return Ok(Box::new(crate::ScriptedOnFrames::new(
            Box::new(cams),
            script,
            status,
        )));
    }
    #[cfg(not(feature = "model"))]
    if p.source == "v4l2" {
        return Err(StartupError::NoModel {
            what: "perception.source = \"v4l2\"",
        });
    }
    Ok(Box::new(ScriptedPerception::new(script)))
}

/// The network on its frame source, loaded and warmed up, the freshness
/// limit checked against its frame time.
#[cfg(feature = "model")]
fn network(
    cfg: &RuntimeConfig,
) -> Result<(Box<dyn PerceptionSource>, ControllerConfig), StartupError> {
    let p = &cfg.perception;
    // A multi-threaded engine is left unpinned: its executor threads should spread.
    let cpu = cfg.realtime.perception.cpu.filter(|_| p.threads <= 1);
    let mut engine = super::load_perception(&p.model_dir, p.threads, cpu).map_err(|source| {
        StartupError::Model {
            dir: p.model_dir.clone(),
            source,
        }
    })?;
    let warm = super::warm_up(&mut engine)?;
    super::check_perception_age(cfg.control.max_perception_age_ms, &warm)?;
    let controller = engine.config().controller;
    let mut camera_status = None;
    let source: Box<dyn neat_perception::FrameSource + Send> = if p.source == "synthetic" {
        Box::new(neat_perception::SyntheticSource::new(400, 300, None))
    } else if p.source == "v4l2" {
        let cams = open_cameras(cfg)?;
        camera_status = Some(cams.status());
        Box::new(cams)
    } else {
        // The frames the recording holds: once they are used up the
        // perception task ends and the results go stale.
        let route = std::path::Path::new(&p.source);
        let source = neat_perception::DatasetSource::recorded_frames(route)
            .and_then(|frames| neat_perception::DatasetSource::open(route, frames))
            .map_err(|error| StartupError::Replay {
                source_name: p.source.clone(),
                error,
            })?;
        Box::new(source)
    };
    let src = crate::ModelPerception::new(engine, source).with_camera_status(camera_status);
    Ok((Box::new(src), controller))
}

/// Without the `model` feature there is no network to run.
#[cfg(not(feature = "model"))]
fn network(
    _cfg: &RuntimeConfig,
) -> Result<(Box<dyn PerceptionSource>, ControllerConfig), StartupError> {
    Err(StartupError::NoModel {
        what: "perception.mode = \"model\"",
    })
}

/// Opens the cameras of `[cameras]`. A camera missing at start is a counted
/// fault (safe stop until it is back), not a refusal; a device that refuses
/// the configured format is a configuration error.
#[cfg(feature = "model")]
fn open_cameras(cfg: &RuntimeConfig) -> Result<neat_cameras::V4l2Source, StartupError> {
    neat_cameras::V4l2Source::open(&cfg.cameras, false).map_err(StartupError::Cameras)
}
