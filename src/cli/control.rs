//! `neat-rt control`: runs the fixed-point NEAT control law over a JSONL file
//! of steps (one controller state for the whole file) and prints one JSON
//! line per step, for checking against other implementations.
//!
//! Input line (official conventions, metres, forward negative y):
//! `{"waypoints": [[x, y], ...], "speed": v, "target": [x, y], "red_light": false}`
//! (`red_light` may also be the official red-light count; non-zero = red).
//! Speed, target and waypoints must lie within the plausibility limits of
//! `neat_models::limits`; a file with no step is an error.
//!
//! Output line: `steer`, `throttle`, `brake` and the official metadata
//! (`speed`, `target`, `desired_speed`, `angle`, `angle_last`,
//! `angle_target`, `angle_final`, `delta`, `aim`), plus `used_target` and
//! the names of any `flags`; with `--raw`, the raw Q16 integers as well.

use anyhow::{bail, Context};
use neat_control::{ControlFlags, ControlInput, ControlOutput, ControllerOptions, NeatController};
use neat_models::limits;
use neat_models::{ControllerConfig, LimitError, NeatConfig};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Read, Write};
use std::path::PathBuf;

/// Arguments of `neat-rt control`.
#[derive(clap::Args)]
pub struct Args {
    /// JSONL file of steps (`-` reads standard input).
    #[arg(long)]
    input: PathBuf,
    /// NEAT config TOML whose `[controller]` table is used (default: official constants).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write the JSONL result here (atomically) instead of standard output.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Also print the raw Q16 integers of every value.
    #[arg(long)]
    raw: bool,
    /// Enable PID output clamps at the law's clips with anti-windup (not official).
    #[arg(long)]
    anti_windup: bool,
}

/// `red_light` as a bool or as the official red-light query count.
#[derive(Deserialize)]
#[serde(untagged)]
enum RedLight {
    Flag(bool),
    Count(f64),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StepIn {
    waypoints: Vec<[f32; 2]>,
    speed: f32,
    target: [f32; 2],
    #[serde(default = "no_red_light")]
    red_light: RedLight,
}

fn no_red_light() -> RedLight {
    RedLight::Flag(false)
}

#[derive(Serialize)]
struct RawOut {
    steer: i32,
    throttle: i32,
    brake: i32,
    desired_speed: i32,
    angle: i32,
    angle_last: i32,
    angle_target: i32,
    angle_final: i32,
    delta: i32,
    aim: [i32; 2],
    flags: u16,
}

#[derive(Serialize)]
struct StepOut {
    steer: f32,
    throttle: f32,
    brake: f32,
    speed: f32,
    target: [f32; 2],
    desired_speed: f32,
    angle: f32,
    angle_last: f32,
    angle_target: f32,
    angle_final: f32,
    delta: f32,
    aim: [f32; 2],
    used_target: bool,
    flags: Vec<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    raw: Option<RawOut>,
}

fn step_out(s: &StepIn, o: &ControlOutput, raw: bool) -> StepOut {
    let m = &o.metadata;
    let r = &o.raw;
    StepOut {
        steer: o.steer,
        throttle: o.throttle,
        brake: o.brake,
        speed: s.speed,
        // Official metadata reports the target in the flipped frame.
        target: [s.target[0], -s.target[1]],
        desired_speed: m.desired_speed,
        angle: m.angle,
        angle_last: m.angle_last,
        angle_target: m.angle_target,
        angle_final: m.angle_final,
        delta: m.delta,
        aim: m.aim,
        used_target: m.used_target,
        flags: o
            .flags
            .iter_names()
            .map(|(n, _)| n.to_ascii_lowercase())
            .collect(),
        raw: raw.then(|| RawOut {
            steer: r.steer.to_bits(),
            throttle: r.throttle.to_bits(),
            brake: r.brake.to_bits(),
            desired_speed: r.desired_speed.to_bits(),
            angle: r.angle.to_bits(),
            angle_last: r.angle_last.to_bits(),
            angle_target: r.angle_target.to_bits(),
            angle_final: r.angle_final.to_bits(),
            delta: r.delta.to_bits(),
            aim: [r.aim[0].to_bits(), r.aim[1].to_bits()],
            flags: o.flags.bits(),
        }),
    }
}

/// Longest line of a steps file, bytes (one step is a few hundred).
const MAX_LINE_BYTES: usize = 64 * 1024;

/// Most steps one file may hold: the output is kept in memory until the end,
/// so that a bad line leaves no partial output.
const MAX_STEPS: usize = 1_000_000;

/// Reads the next line (at most [`MAX_LINE_BYTES`], UTF-8) into `buf`;
/// `no` becomes its 1-based number. `None` at the end of the input.
fn next_line<'b>(
    reader: &mut dyn BufRead,
    buf: &'b mut Vec<u8>,
    name: &str,
    no: &mut usize,
) -> anyhow::Result<Option<&'b str>> {
    buf.clear();
    *no += 1;
    let n = reader
        .take(MAX_LINE_BYTES as u64 + 1)
        .read_until(b'\n', buf)
        .with_context(|| format!("{name}: cannot read line {no}"))?;
    if n == 0 {
        return Ok(None);
    }
    if buf.last() == Some(&b'\n') {
        buf.pop();
    }
    if buf.len() > MAX_LINE_BYTES {
        bail!("{name} line {no}: longer than {MAX_LINE_BYTES} bytes (MAX_LINE_BYTES)");
    }
    let text = std::str::from_utf8(buf).with_context(|| format!("{name} line {no}: not UTF-8"))?;
    Ok(Some(text))
}

/// The physical plausibility limits of one step (speed, target, waypoint range).
fn check_step(s: &StepIn) -> Result<(), LimitError> {
    limits::check_speed_mps(s.speed.into())?;
    limits::check_target_m(s.target.map(f64::from))?;
    limits::check_waypoints_m(&s.waypoints)
}

fn controller_config(args: &Args) -> anyhow::Result<ControllerConfig> {
    Ok(match &args.config {
        Some(path) => NeatConfig::from_file(path)?.controller,
        None => ControllerConfig::default(),
    })
}

/// Runs `neat-rt control`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = controller_config(&args)?;
    let opts = if args.anti_windup {
        ControllerOptions::anti_windup_at_law_clips(&cfg)
    } else {
        ControllerOptions::default()
    };
    let mut ctl = NeatController::try_new(&cfg, opts)?;
    let name = args.input.display().to_string();
    let mut reader: Box<dyn BufRead> = if name == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        let f = std::fs::File::open(&args.input)
            .with_context(|| format!("cannot open steps file {name}"))?;
        Box::new(std::io::BufReader::new(f))
    };
    let mut out = Vec::new();
    let mut steps = 0usize;
    let mut buf = Vec::new();
    let mut no = 0usize;
    while let Some(line) = next_line(&mut reader, &mut buf, &name, &mut no)? {
        if line.trim().is_empty() {
            continue;
        }
        if steps == MAX_STEPS {
            bail!("{name} line {no}: more than {MAX_STEPS} steps (MAX_STEPS)");
        }
        let at = || format!("{name} line {no}");
        let s: StepIn = serde_json::from_str(line).with_context(at)?;
        let red_light = match s.red_light {
            RedLight::Flag(b) => b,
            RedLight::Count(c) if c.is_finite() && c >= 0.0 => c != 0.0,
            RedLight::Count(c) => bail!("{}: `red_light` count {c} must be finite and >= 0", at()),
        };
        check_step(&s).with_context(at)?;
        let o = ctl
            .step(&ControlInput {
                waypoints_m: &s.waypoints,
                speed_mps: s.speed,
                target_m: s.target,
                red_light,
            })
            .with_context(at)?;
        if o.flags.intersects(
            ControlFlags::WAYPOINT_SATURATED
                | ControlFlags::SPEED_SATURATED
                | ControlFlags::TARGET_SATURATED,
        ) {
            tracing::warn!("{}: input saturated ({:?})", at(), o.flags);
        }
        serde_json::to_writer(&mut out, &step_out(&s, &o, args.raw))?;
        out.push(b'\n');
        steps += 1;
    }
    if steps == 0 {
        bail!("steps file {name} holds no steps (empty, or only blank lines)");
    }
    match &args.output {
        Some(path) => {
            neat_models::manifest::write_atomic(path, &out)?;
            tracing::info!("{steps} steps written to {}", path.display());
        }
        None => std::io::stdout().lock().write_all(&out)?,
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(input: PathBuf, output: PathBuf, raw: bool) -> Args {
        Args {
            input,
            config: None,
            output: Some(output),
            raw,
            anti_windup: false,
        }
    }

    #[test]
    fn runs_steps_through_one_state() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("steps.jsonl");
        let line = r#"{"waypoints": [[0.5, -1.0], [1.0, -2.0], [1.5, -3.0], [2.0, -4.0]], "speed": 1.0, "target": [3.0, -20.0], "red_light": false}"#;
        let red = r#"{"waypoints": [[0.0, -1.0], [0.0, -2.0], [0.0, -3.0], [0.0, -4.0]], "speed": 1.0, "target": [0.0, -20.0], "red_light": 2}"#;
        std::fs::write(&input, format!("{line}\n{line}\n\n{red}\n")).unwrap();
        let output = dir.path().join("out.jsonl");
        run(args(input, output.clone(), true)).unwrap();
        let text = std::fs::read_to_string(&output).unwrap();
        let rows: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(rows.len(), 3);
        for key in [
            "steer",
            "throttle",
            "brake",
            "desired_speed",
            "angle",
            "angle_last",
            "angle_target",
            "angle_final",
            "delta",
            "aim",
        ] {
            assert!(rows[0].get(key).is_some(), "missing {key}");
        }
        // Same input twice: the integral window makes the second steer differ.
        assert_ne!(rows[0]["steer"], rows[1]["steer"]);
        assert!(rows[0]["raw"]["steer"].is_i64());
        // Red-light count > 0 stops the car.
        assert_eq!(rows[2]["brake"], 1.0);
        assert_eq!(rows[2]["desired_speed"], 0.0);
    }

    #[test]
    fn bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("steps.jsonl");
        let output = dir.path().join("out.jsonl");
        let ok =
            r#"{"waypoints": [[0.0, -1.0], [0.0, -2.0]], "speed": 1.0, "target": [0.0, -20.0]}"#;
        std::fs::write(
            &input,
            format!(
                "{ok}\n{{\"waypoints\": [[0.0, -1.0]], \"speed\": 1.0, \"target\": [0.0, -2.0]}}\n"
            ),
        )
        .unwrap();
        let e = run(args(input.clone(), output.clone(), false)).unwrap_err();
        let msg = format!("{e:#}");
        assert!(msg.contains("line 2") && msg.contains("waypoints"), "{msg}");
        std::fs::write(
            &input,
            format!("{ok}\n{{\"waypoints\": [], \"sped\": 1.0}}\n"),
        )
        .unwrap();
        let msg = format!(
            "{:#}",
            run(args(input.clone(), output.clone(), false)).unwrap_err()
        );
        assert!(msg.contains("line 2") && msg.contains("sped"), "{msg}");
        assert!(!output.exists(), "no partial output on error");
    }
}
