//! Encoder timing by mode, interleaved frame by frame in one process so the
//! modes see the same machine state: `encoder.onnx` and the split encoder,
//! at 1 and 2 threads.
//!
//! `cargo run --example encoder_modes -- <model dir> [frames]`; prints
//! min / p50 / max of the encoder stage per mode and the ratios of the p50s.

use neat_perception::{
    CameraFrame, EncoderMode, FrameSource, Perception, PerceptionOptions, PlanStart,
    SyntheticSource,
};
use std::path::PathBuf;
use std::time::Duration;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(
        args.next()
            .ok_or("usage: encoder_modes <model dir> [frames]")?,
    );
    let frames: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(10);
    let modes = [
        ("whole, 1 thread", EncoderMode::Whole, 1),
        ("split, 1 worker", EncoderMode::Split, 1),
        ("whole, 2 threads", EncoderMode::Whole, 2),
        ("split, 2 workers", EncoderMode::Split, 2),
    ];
    let mut engines = Vec::new();
    for (name, mode, threads) in modes {
        let opts = PerceptionOptions {
            threads,
            plan_start: PlanStart::Fresh,
        };
        engines.push((name, Perception::load_with_encoder(&dir, opts, mode)?));
    }
    let mut src = SyntheticSource::new(400, 300, None);
    let mut frame = CameraFrame::blank(400, 300);
    let mut times: Vec<Vec<Duration>> = vec![Vec::new(); engines.len()];
    for i in 0..frames + 1 {
        src.next_frame(&mut frame)?;
        for (k, (_, p)) in engines.iter_mut().enumerate() {
            let out = p.run(&frame)?;
            if i > 0 {
                times[k].push(out.timings.encoder); // frame 0 is warm-up
            }
        }
    }
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let mut p50s = Vec::new();
    println!("encoder_ms over {frames} frames (interleaved):");
    for ((name, _), t) in engines.iter().zip(&mut times) {
        t.sort();
        let p50 = t[t.len() / 2];
        p50s.push(ms(p50));
        println!(
            "  {name:<18} min {:7.1}  p50 {:7.1}  max {:7.1}",
            ms(t[0]),
            ms(p50),
            ms(t[t.len() - 1])
        );
    }
    println!(
        "p50 ratios: whole1/split2 {:.2}x, whole2/split2 {:.2}x, whole1/whole2 {:.2}x, split1/split2 {:.2}x",
        p50s[0] / p50s[3],
        p50s[2] / p50s[3],
        p50s[0] / p50s[2],
        p50s[1] / p50s[3]
    );
    Ok(())
}
