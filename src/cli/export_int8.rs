//! `neat-rt export --precision int8`: calibration on a frame set, the int8
//! export measured against the fp32 export of the same weights on frames
//! distinct from the calibration frames, and refused when it misses the
//! accuracy contract (`neat_models::precision`).

use anyhow::Context;
use neat_export::calibrate::calibrate_trunk;
use neat_export::{export_model, ExportError, ExportExtras, ExportOptions, Int8Export, WeightSet};
use neat_models::manifest::WeightsSource;
use neat_models::precision::AccuracyFigures;
use neat_models::{Manifest, NeatConfig};
use neat_perception::accuracy::{camera_crops, compare_with_reference, read_frame_set};
use neat_perception::{CameraFrame, Perception, PerceptionOptions};
use std::path::{Path, PathBuf};

/// Where the frames of an int8 export come from.
pub struct Int8Frames<'a> {
    /// `--calibration`: a frame set (see `neat_perception::accuracy::read_frame_set`).
    pub calibration: &'a Path,
    /// `--evaluation`: a second frame set; without it the calibration set is
    /// split, its first half calibrates and its second half evaluates.
    pub evaluation: Option<&'a Path>,
    /// Threads of the two models during the evaluation.
    pub threads: usize,
}

/// A directory removed when dropped (the fp32 reference export).
struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn split_frames(
    frames: &Frames,
) -> anyhow::Result<(&[CameraFrame], &[CameraFrame], String, String)> {
    match &frames.evaluation {
        Some((eval, eval_path)) => Ok((
            &frames.calibration,
            eval,
            frames.calibration_path.display().to_string(),
            eval_path.display().to_string(),
        )),
        None => {
            let n = frames.calibration.len();
            anyhow::ensure!(
                n >= 2,
                "--calibration {} holds {n} frame(s); without --evaluation its first half calibrates and its second half evaluates, so it needs at least 2",
                frames.calibration_path.display()
            );
            let half = n.div_ceil(2);
            let p = frames.calibration_path.display();
            Ok((
                &frames.calibration[..half],
                &frames.calibration[half..],
                format!("{p} (frames 1-{half} of {n})"),
                format!("{p} (frames {}-{n} of {n})", half + 1),
            ))
        }
    }
}

struct Frames {
    calibration: Vec<CameraFrame>,
    calibration_path: PathBuf,
    evaluation: Option<(Vec<CameraFrame>, PathBuf)>,
}

/// Exports `weights` with int8 trunks into `out`: calibrates on the
/// calibration frames, exports fp32 into a temporary directory as the
/// reference, and commits the int8 export only within the accuracy contract.
pub fn export_int8(
    weights: &WeightSet,
    source: WeightsSource,
    cfg: &NeatConfig,
    out: &Path,
    opts: ExportOptions,
    sets: Int8Frames<'_>,
) -> anyhow::Result<Manifest> {
    let frames = Frames {
        calibration: read_frame_set(sets.calibration)
            .with_context(|| format!("--calibration {}", sets.calibration.display()))?,
        calibration_path: sets.calibration.to_path_buf(),
        evaluation: match sets.evaluation {
            Some(p) => Some((
                read_frame_set(p).with_context(|| format!("--evaluation {}", p.display()))?,
                p.to_path_buf(),
            )),
            None => None,
        },
    };
    let (cal, eval, cal_source, eval_source) = split_frames(&frames)?;
    let crops = camera_crops(cal, cfg).context("calibration crops")?;
    let scales = calibrate_trunk(weights, cfg, &crops).context("calibrating the int8 trunk")?;
    let reference = TempDir(
        std::env::temp_dir().join(format!("neat-export-fp32-reference-{}", std::process::id())),
    );
    if reference.0.exists() {
        std::fs::remove_dir_all(&reference.0)
            .with_context(|| format!("removing {}", reference.0.display()))?;
    }
    export_model(
        weights,
        source.clone(),
        cfg,
        &reference.0,
        opts,
        ExportExtras::None,
    )
    .context("exporting the fp32 reference")?;
    let options = PerceptionOptions {
        threads: sets.threads.max(1),
        ..Default::default()
    };
    let mut fp32 = Perception::load(&reference.0, options).context("loading the fp32 reference")?;
    let eval_err = |e: neat_perception::PerceptionError| ExportError::Evaluation {
        precision: "int8",
        message: format!("{e:#}"),
    };
    let mut evaluate = |dir: &Path| -> Result<AccuracyFigures, ExportError> {
        let mut int8 = Perception::load(dir, options).map_err(eval_err)?;
        compare_with_reference(&mut fp32, &mut int8, eval).map_err(eval_err)
    };
    let int8 = Int8Export {
        scales: &scales,
        calibration_source: cal_source,
        calibration_frames: cal.len(),
        evaluation_source: eval_source,
        evaluate: &mut evaluate,
    };
    Ok(export_model(
        weights,
        source,
        cfg,
        out,
        opts,
        ExportExtras::Int8(int8),
    )?)
}
