//! The network before the run: loaded on the perception core, warmed up on
//! two synthetic frames, and the freshness limit checked against the
//! measured frame time.

use super::StartupError;
use neat_perception::{CameraFrame, FrameSource, Perception, PerceptionOptions, SyntheticSource};
use std::path::Path;

/// Loads the network on a thread pinned to `cpu` (`None`: unpinned), so that
/// the split encoder's workers it starts inherit the pin and stay off the
/// control core. The trunk forms come from the model's `tuning.json` where
/// it is valid for this machine (`Perception::load_tuned`); the tuning in
/// use is logged.
pub fn load_perception(
    dir: &Path,
    threads: usize,
    cpu: Option<usize>,
) -> Result<Perception, neat_perception::PerceptionError> {
    let engine = crate::rt::on_cpu(cpu, "perception load", || {
        Perception::load_tuned(
            dir,
            PerceptionOptions {
                threads,
                ..Default::default()
            },
        )
    })?;
    tracing::info!("perception tuning: {}", engine.tuning().describe());
    Ok(engine)
}

/// Frame times of the network's warm-up, ms.
#[derive(Debug, Clone, Copy)]
pub struct WarmUp {
    /// The fastest warm-up frame.
    pub fastest_ms: f64,
    /// The slowest warm-up frame (the first: caches, first allocations).
    pub slowest_ms: f64,
}

/// Runs two frames of a synthetic source through the network before the
/// loop starts (first allocations, caches), times them, and resets the plan
/// grid so the run starts as if nothing had been seen.
pub fn warm_up(engine: &mut Perception) -> Result<WarmUp, StartupError> {
    let mut src = SyntheticSource::new(400, 300, None);
    let mut frame = CameraFrame::blank(400, 300);
    let (mut fastest_ms, mut slowest_ms) = (f64::INFINITY, 0.0f64);
    for _ in 0..2 {
        src.next_frame(&mut frame).map_err(StartupError::WarmUp)?;
        let t0 = std::time::Instant::now();
        engine.run(&frame).map_err(StartupError::WarmUp)?;
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        fastest_ms = fastest_ms.min(ms);
        slowest_ms = slowest_ms.max(ms);
    }
    engine.reset();
    Ok(WarmUp {
        fastest_ms,
        slowest_ms,
    })
}

/// Refuses a freshness limit that no result can meet: a result is at least
/// one frame old when it lands, so with `control.max_perception_age_ms`
/// below the fastest warm-up frame every result would be stale and the
/// vehicle would never leave the safe stop.
pub fn check_perception_age(limit_ms: f64, warm: &WarmUp) -> Result<(), StartupError> {
    if warm.fastest_ms > limit_ms {
        return Err(StartupError::PerceptionAge {
            limit_ms,
            fastest_ms: warm.fastest_ms,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perception_age_limit_below_one_frame_is_refused_by_name() {
        let warm = WarmUp {
            fastest_ms: 412.0,
            slowest_ms: 530.0,
        };
        assert!(check_perception_age(500.0, &warm).is_ok());
        let e = check_perception_age(250.0, &warm).unwrap_err().to_string();
        assert!(e.contains("control.max_perception_age_ms = 250 ms"), "{e}");
        assert!(e.contains("412 ms"), "{e}");
    }
}
