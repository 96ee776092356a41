//! `neat_perception::Perception` on the seeded model (exported with the CLI):
//! plan-start policies, state reuse across frames, the red-light rule, input
//! checks and the image history for seq_len > 1.

mod common;

use neat_perception::{
    CameraFrame, Perception, PerceptionError, PerceptionOptions, PlanStart, SyntheticSource,
};
use std::path::{Path, PathBuf};

fn export(dir: &Path, name: &str, toml: &str) -> PathBuf {
    let model = dir.join(name);
    let cfg = dir.join(format!("{name}.toml"));
    std::fs::write(&cfg, toml).unwrap();
    common::export_model(
        &[
            "--seed".as_ref(),
            "1".as_ref(),
            "--config".as_ref(),
            cfg.as_os_str(),
        ],
        &model,
    )
}

fn frames(n: u64) -> Vec<CameraFrame> {
    SyntheticSource::collect(400, 300, n)
}

fn bits(w: &[[f32; 2]]) -> Vec<u32> {
    w.iter().flatten().map(|v| v.to_bits()).collect()
}

#[test]
fn plan_start_policies_state_reuse_and_input_checks() {
    let tmp = tempfile::tempdir().unwrap();
    let model = export(tmp.path(), "m", "");
    let fs = frames(3);
    let mut fresh = Perception::load(
        &model,
        PerceptionOptions {
            threads: 1,
            plan_start: PlanStart::Fresh,
        },
    )
    .unwrap();
    let mut warm = Perception::load(&model, PerceptionOptions::default()).unwrap();
    assert_eq!(warm.options().plan_start, PlanStart::Warm);

    // Same first frame: identical (both start from the official grid).
    let a = fresh.run(&fs[0]).unwrap();
    let b = warm.run(&fs[0]).unwrap();
    assert_eq!(bits(&a.waypoints_m), bits(&b.waypoints_m));
    assert_eq!(a.waypoints_m.len(), 4);
    assert!(a.timings.encoder > std::time::Duration::ZERO);

    // Second frame: the warm grid starts from frame 0's refined points.
    let a1 = fresh.run(&fs[1]).unwrap();
    let b1 = warm.run(&fs[1]).unwrap();
    assert_ne!(bits(&a1.waypoints_m), bits(&b1.waypoints_m));
    // Warm start is exactly "plan grid += offsets" carried over.
    let cfg = warm.config().clone();
    assert_ne!(
        warm.plan_grid(),
        neat_models::grid::plan_grid(&cfg).as_slice()
    );

    // Fresh runs are independent of history: frame 1 alone gives the same bits.
    let mut again = Perception::load(
        &model,
        PerceptionOptions {
            threads: 1,
            plan_start: PlanStart::Fresh,
        },
    )
    .unwrap();
    let c1 = again.run(&fs[1]).unwrap();
    assert_eq!(bits(&a1.waypoints_m), bits(&c1.waypoints_m));
    assert_eq!(a1.red_light_count, c1.red_light_count);
    assert_eq!(fresh.raw(), again.raw());

    // reset() on engage: the warm instance behaves like a fresh one again.
    warm.reset();
    let b2 = warm.run(&fs[1]).unwrap();
    assert_eq!(bits(&b2.waypoints_m), bits(&c1.waypoints_m));

    // Non-finite inputs are refused by name and leave the state usable.
    let mut bad = fs[2].clone();
    bad.speed_mps = f32::NAN;
    let e = fresh.run(&bad).unwrap_err();
    assert!(
        matches!(
            e,
            PerceptionError::NonFinite {
                name: "speed_mps",
                ..
            }
        ),
        "{e}"
    );
    bad = fs[2].clone();
    bad.target_point_m[1] = f32::INFINITY;
    let e = fresh.run(&bad).unwrap_err();
    assert!(e.to_string().contains("target_point_m.y"), "{e}");
    bad = fs[2].clone();
    bad.left = neat_perception::image::RgbImage::new(200, 300);
    let e = fresh.run(&bad).unwrap_err();
    assert!(e.to_string().contains("left camera"), "{e}");
    let ok = fresh.run(&fs[1]).unwrap();
    assert_eq!(bits(&ok.waypoints_m), bits(&a1.waypoints_m));

    // Raw outputs have the contract sizes.
    let raw = fresh.raw().clone();
    assert_eq!(raw.plan_occupancy.len(), 5 * 5);
    assert_eq!(raw.plan_offsets.len(), 2 * 5);
    assert_eq!(raw.light_occupancy.len(), 5 * 512);

    // BEV maps: the field on the plan grid through field_maps equals the raw
    // plan logits of the frame (same features, same queries).
    let grid = neat_models::grid::plan_grid(&cfg);
    let maps = fresh.field_maps(&grid, true).unwrap();
    assert_eq!(maps.occupancy, raw.plan_occupancy);
    assert_eq!(maps.attention.as_ref().unwrap().len(), 192 * 5);
}

#[test]
fn red_light_rule_and_image_history() {
    let tmp = tempfile::tempdir().unwrap();
    // red_light_mult = 1 disables the light decode in the official `plan`.
    let off = export(
        tmp.path(),
        "nolight",
        "[controller]\nred_light_mult = 1.0\n",
    );
    let on = export(tmp.path(), "light", "");
    let fs = frames(1);
    let opts = PerceptionOptions {
        threads: 1,
        plan_start: PlanStart::Fresh,
    };
    let a = Perception::load(&on, opts).unwrap().run(&fs[0]).unwrap();
    let b = Perception::load(&off, opts).unwrap().run(&fs[0]).unwrap();
    assert_eq!(b.red_light_count, 0);
    assert!(!b.red_light);
    assert_eq!(bits(&a.waypoints_m), bits(&b.waypoints_m));
    println!("synthetic frame 0: red-light count {}", a.red_light_count);

    // seq_len 2: the first frame fills the history, then the oldest slot shifts out.
    let seq = export(tmp.path(), "seq2", "seq_len = 2\n");
    let fs = frames(2);
    let mut p = Perception::load(&seq, opts).unwrap();
    p.run(&fs[0]).unwrap();
    let plane = 3 * 256 * 256;
    let imgs = p.encoder_images().to_vec();
    assert_eq!(imgs.len(), 6 * plane);
    assert_eq!(imgs[..3 * plane], imgs[3 * plane..]);
    p.run(&fs[1]).unwrap();
    let imgs2 = p.encoder_images();
    assert_eq!(imgs2[..3 * plane], imgs[3 * plane..]);
    assert_ne!(imgs2[3 * plane..], imgs[3 * plane..]);
    assert_eq!(p.run(&fs[1]).unwrap().waypoints_m.len(), 4);
}
