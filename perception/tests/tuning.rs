//! A model directory whose `tuning.json` picks trunk forms other than the
//! export's own: the engine runs those graphs and its outputs stay within
//! the golden tolerance of the export's own forms on the same frames; a
//! tuning for another CPU is ignored with the reason and the export's own
//! forms run; a tuning that measured the one-graph encoder faster at the
//! engine's thread count runs it, the same function again.

mod common;

use common::max_abs_diff;
use neat_export::export::{export_model, ExportExtras, WeightsInput, TRUNK_FORMS};
use neat_export::ExportOptions;
use neat_models::contract::{ENCODER_HEAD_FILE, ENCODER_TAIL_FILE};
use neat_models::manifest::trunk_form_file;
use neat_models::{Manifest, NeatConfig};
use neat_perception::kernels::TRACT_VERSION;
use neat_perception::tuning::{model_sha256, FrameCandidate, Timing, TUNING_FORMAT};
use neat_perception::Tuning;
use neat_perception::{
    CpuSignature, EncoderMode, Perception, PerceptionOptions, PlanStart, SyntheticSource,
};
use std::path::{Path, PathBuf};

/// The golden tolerance (`export/tests/golden.rs`).
const TOL: f32 = 1e-4;

fn export_all_forms(dir: &Path) -> PathBuf {
    let out = dir.join("model");
    let cfg = NeatConfig::default();
    let (w, source) = WeightsInput::Seed(1).load(&cfg).unwrap();
    let opts = ExportOptions {
        verify_with_tract: false,
        ..ExportOptions::default()
    };
    export_model(
        &w,
        source,
        &cfg,
        &out,
        opts,
        ExportExtras::TrunkForms(&TRUNK_FORMS),
    )
    .unwrap();
    out
}

fn tuning(dir: &Path, head: &str, tail: &str, cpu: CpuSignature) -> Tuning {
    Tuning {
        format: TUNING_FORMAT,
        cpu,
        tract_version: TRACT_VERSION.to_string(),
        model_sha256: model_sha256(dir).unwrap(),
        head_form: head.into(),
        tail_form: tail.into(),
        threads: 1,
        head_candidates: vec![],
        tail_candidates: vec![],
        frames: vec![],
    }
}

#[test]
fn tuned_forms_load_and_keep_the_outputs_a_foreign_tuning_is_ignored() {
    let tmp = tempfile::tempdir().unwrap();
    let model = export_all_forms(tmp.path());
    let m = Manifest::load_verified(&model).unwrap();
    assert_eq!(m.exporter.conv_form, "winograd");
    for trunk in [ENCODER_HEAD_FILE, ENCODER_TAIL_FILE] {
        let forms: Vec<String> = m.trunk_forms(trunk).into_iter().map(|(f, _)| f).collect();
        assert_eq!(forms, ["winograd", "direct", "winograd4"], "{trunk}");
    }
    let opts = PerceptionOptions {
        threads: 1,
        plan_start: PlanStart::Fresh,
    };
    let mut own = Perception::load_tuned(&model, opts).unwrap();
    assert_eq!(own.tuning().status, "absent");

    tuning(&model, "direct", "winograd4", CpuSignature::detect())
        .save(&model)
        .unwrap();
    let mut tuned = Perception::load_tuned(&model, opts).unwrap();
    let t = tuned.tuning();
    assert_eq!(t.status, "applied", "{t:?}");
    assert_eq!(
        (t.head_form.as_str(), t.tail_form.as_str()),
        ("direct", "winograd4")
    );
    // Other graphs run: their matrix products differ from the export's own forms'.
    assert_ne!(tuned.kernel_uses(), own.kernel_uses());

    for frame in SyntheticSource::collect(400, 300, 2) {
        let a = own.run(&frame).unwrap();
        let b = tuned.run(&frame).unwrap();
        let fa = own.features().unwrap().to_vec();
        let fb = tuned.features().unwrap().to_vec();
        let d = max_abs_diff(&fa, &fb);
        assert!(d <= TOL, "features differ by {d}");
        let wa: Vec<f32> = a.waypoints_m.iter().flatten().copied().collect();
        let wb: Vec<f32> = b.waypoints_m.iter().flatten().copied().collect();
        let d = max_abs_diff(&wa, &wb);
        assert!(d <= TOL, "waypoints differ by {d} m");
        let d = max_abs_diff(&own.raw().plan_occupancy, &tuned.raw().plan_occupancy);
        assert!(d <= TOL, "plan occupancy differs by {d}");
        let d = max_abs_diff(&own.raw().light_occupancy, &tuned.raw().light_occupancy);
        assert!(d <= TOL, "light occupancy differs by {d}");
        assert_eq!(a.red_light_count, b.red_light_count);
    }

    // Measured on another machine: ignored, the export's own forms run.
    let foreign = CpuSignature::from_cpuinfo(
        "vendor_id : GenuineIntel\nmodel name : Intel Xeon\nflags : avx2 fma avx512f\n",
        "x86_64",
    );
    tuning(&model, "direct", "winograd4", foreign)
        .save(&model)
        .unwrap();
    let p = Perception::load_tuned(&model, opts).unwrap();
    let t = p.tuning();
    assert_eq!(t.status, "ignored");
    assert!(
        t.reason.as_deref().unwrap().contains("another CPU"),
        "{t:?}"
    );
    assert_eq!(
        (t.head_form.as_str(), t.tail_form.as_str()),
        ("winograd", "winograd")
    );
    assert_eq!(p.kernel_uses(), own.kernel_uses());

    // The one-graph encoder measured faster at one thread: it runs there (in
    // the export's own form), not at a thread count the tuning did not measure.
    let ms = |v: f64| Timing::of(&mut [v]).unwrap();
    let mut whole_faster = tuning(&model, "direct", "winograd4", CpuSignature::detect());
    whole_faster.frames = vec![FrameCandidate {
        threads: 1,
        tuned: ms(2.0),
        default: ms(2.0),
        whole: ms(1.0),
    }];
    whole_faster.save(&model).unwrap();
    let mut whole = Perception::load_tuned(&model, opts).unwrap();
    assert_eq!(whole.encoder_mode(), EncoderMode::Whole);
    let t = whole.tuning();
    assert_eq!((t.status, t.encoder), ("applied", "whole"), "{t:?}");
    assert_eq!(
        (t.head_form.as_str(), t.tail_form.as_str()),
        ("winograd", "winograd")
    );
    assert!(t.describe().contains("encoder whole"), "{}", t.describe());
    let frame = &SyntheticSource::collect(400, 300, 1)[0];
    let a = own.run(frame).unwrap();
    let b = whole.run(frame).unwrap();
    let wa: Vec<f32> = a.waypoints_m.iter().flatten().copied().collect();
    let wb: Vec<f32> = b.waypoints_m.iter().flatten().copied().collect();
    let d = max_abs_diff(&wa, &wb);
    assert!(d <= TOL, "waypoints differ by {d} m");
    let two = PerceptionOptions { threads: 2, ..opts };
    let split = Perception::load_tuned(&model, two).unwrap();
    assert_eq!(split.encoder_mode(), EncoderMode::Split);
    assert_eq!(split.tuning().encoder, "split");

    // Asking for a form the model does not list names the forms it has.
    let e = Perception::load_with_trunk_forms(&model, opts, "winograd", "fft")
        .err()
        .expect("an unlisted form is refused")
        .to_string();
    assert!(
        e.contains("encoder_tail.onnx") && e.contains("not `fft`"),
        "{e}"
    );
    assert!(e.contains("\"direct\""), "{e}");
    assert!(model
        .join(trunk_form_file(ENCODER_TAIL_FILE, "direct"))
        .is_file());
}
