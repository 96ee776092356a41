//! Recordings of `neat-rt run` for other tools: every file of a run's
//! telemetry and real-time log, as MCAP (JSON-schema channels that Foxglove
//! plots without plug-ins), CSV with unit-named columns (PlotJuggler) or
//! JSON Lines. Timestamps are CLOCK_MONOTONIC as recorded plus UTC from each
//! file's clock anchor. A candump log of the bus (`logging.can`) joins as
//! the `/neat/can` topic, its wall-clock times mapped onto CLOCK_MONOTONIC
//! through the run's clock anchor.

use anyhow::Context;
use neat_runtime::framing::ClockAnchor;
use neat_runtime::recorder::run_files;
use neat_runtime::rtlog::{self, DecodedCallsite, DecodedEvent, Kind};
use neat_runtime::telemetry::{self, TickRecord};
use serde_json::{json, Map, Value};
use std::io::Write;
use std::path::{Path, PathBuf};

/// A tick with the clock anchor of its file.
#[derive(Debug, Clone)]
pub struct Tick {
    /// The record.
    pub rec: TickRecord,
    /// Its file's anchor (`None` when the header was damaged).
    pub anchor: Option<ClockAnchor>,
}

/// A log event with its callsite and clock anchor.
#[derive(Debug, Clone)]
pub struct Event {
    /// The decoded event.
    pub ev: DecodedEvent,
    /// Its callsite (`None` for an id the table does not know).
    pub site: Option<DecodedCallsite>,
    /// Its file's anchor.
    pub anchor: Option<ClockAnchor>,
}

/// Everything read from one run.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// Ticks in file order.
    pub ticks: Vec<Tick>,
    /// Log events in file order.
    pub events: Vec<Event>,
    /// CAN frames of the candump log, in file order.
    pub can: Vec<neat_can::candump::LogRecord>,
    /// Files read.
    pub files: Vec<PathBuf>,
    /// What was skipped (damage), one line per region.
    pub warnings: Vec<String>,
}

/// Reads the telemetry of the run that wrote `file` (every segment).
pub fn load_telemetry(file: &Path, into: &mut Recording) -> anyhow::Result<()> {
    for p in run_files(file) {
        let f = telemetry::open_file(&p)?;
        let anchor = f.header.map(|h| h.anchor);
        into.ticks
            .extend(f.records.into_iter().map(|rec| Tick { rec, anchor }));
        for d in f.damage {
            into.warnings
                .push(format!("telemetry {}: {d}", p.display()));
        }
        into.files.push(p);
    }
    Ok(())
}

/// Reads the log of the run that wrote `file` (every segment).
pub fn load_log(file: &Path, into: &mut Recording) -> anyhow::Result<()> {
    for p in run_files(file) {
        let f = rtlog::open_file(&p)?;
        let anchor = f.header.map(|h| h.anchor);
        for ev in f.events {
            let site = f.callsites.get(usize::from(ev.event.callsite)).cloned();
            into.events.push(Event { ev, site, anchor });
        }
        for d in f.damage {
            into.warnings.push(format!("log {}: {d}", p.display()));
        }
        into.files.push(p);
    }
    Ok(())
}

/// Reads the candump log of the run that wrote `file` (every segment). A
/// line that does not parse (a torn last line after a crash) is skipped
/// with a warning; the rest of the file is kept.
pub fn load_can(file: &Path, into: &mut Recording) -> anyhow::Result<()> {
    for p in run_files(file) {
        let reader = neat_can::candump::open_log_file(&p)
            .with_context(|| format!("CAN log {}", p.display()))?;
        for rec in reader {
            match rec {
                Ok(r) => into.can.push(r),
                Err(e) => into.warnings.push(format!("CAN log {}: {e}", p.display())),
            }
        }
        into.files.push(p);
    }
    Ok(())
}

/// One output channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// Per-tick timing, inputs, controller output, state and faults.
    Telemetry,
    /// Per-tick actuation sent.
    Actuation,
    /// One message per new perception result used.
    Perception,
    /// State and fault-set changes (from the log).
    State,
    /// Every log event.
    Events,
    /// Every CAN frame of the candump log, decoded by the DBC contract.
    Can,
}

/// Every topic, in channel order.
pub const TOPICS: [Topic; 6] = [
    Topic::Telemetry,
    Topic::Actuation,
    Topic::Perception,
    Topic::State,
    Topic::Events,
    Topic::Can,
];

type Fields = &'static [(&'static str, &'static str)];

impl Topic {
    /// The channel's topic name.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Telemetry => "/neat/telemetry",
            Topic::Actuation => "/neat/actuation",
            Topic::Perception => "/neat/perception",
            Topic::State => "/neat/state",
            Topic::Events => "/neat/events",
            Topic::Can => "/neat/can",
        }
    }

    fn fields(self) -> Fields {
        match self {
            Topic::Telemetry => &[
                ("tick", "integer"),
                ("deadline_mono_ns", "integer"),
                ("woke_mono_ns", "integer"),
                ("wake_latency_us", "number"),
                ("compute_us", "number"),
                ("speed_mps", "number"),
                ("yaw_rate_radps", "number"),
                ("desired_speed_mps", "number"),
                ("ctrl_steer_norm", "number"),
                ("ctrl_throttle_norm", "number"),
                ("ctrl_brake_norm", "number"),
                ("overruns", "integer"),
                ("fault_bits", "integer"),
                ("faults", "string"),
                ("state", "string"),
            ],
            Topic::Actuation => &[
                ("steer_norm", "number"),
                ("throttle_norm", "number"),
                ("brake_norm", "number"),
                ("limited", "boolean"),
                ("state", "string"),
            ],
            Topic::Perception => &[
                ("seq", "integer"),
                ("capture_mono_ns", "integer"),
                ("latency_ms", "number"),
                ("age_ms", "number"),
                ("red_light", "boolean"),
            ],
            Topic::State => &[
                ("change", "string"),
                ("from", "string"),
                ("to", "string"),
                ("faults", "string"),
                ("previous_faults", "string"),
            ],
            Topic::Events => &[
                ("level", "string"),
                ("message", "string"),
                ("text", "string"),
                ("callsite", "integer"),
                ("fields", "object"),
            ],
            Topic::Can => &[
                ("iface", "string"),
                ("id", "integer"),
                ("name", "string"),
                ("dlc", "integer"),
                ("data_hex", "string"),
                ("valid", "boolean"),
                ("error", "string"),
                ("signals", "object"),
            ],
        }
    }

    /// JSON Schema of the channel's messages.
    pub fn schema(self) -> Value {
        let mut props = Map::new();
        props.insert("t_mono_ns".into(), json!({"type": "integer"}));
        props.insert("t_utc_ns".into(), json!({"type": ["integer", "null"]}));
        for (name, ty) in self.fields() {
            // NaN (a stage that did not run) is written as null.
            let t = if *ty == "number" {
                json!(["number", "null"])
            } else {
                json!(ty)
            };
            props.insert((*name).into(), json!({ "type": t }));
        }
        json!({"type": "object", "title": self.name(), "properties": props})
    }
}

/// One message of one topic.
#[derive(Debug, Clone)]
pub struct Message {
    /// Its topic.
    pub topic: Topic,
    /// CLOCK_MONOTONIC, ns.
    pub t_mono_ns: u64,
    /// UTC (CLOCK_REALTIME), ns, where the file's anchor survived.
    pub t_utc_ns: Option<u64>,
    /// Fields (without the timestamps).
    pub body: Map<String, Value>,
}

impl Message {
    /// The message as one JSON object with its timestamps.
    pub fn to_json(&self) -> Value {
        let mut m = Map::new();
        m.insert("t_mono_ns".into(), json!(self.t_mono_ns));
        m.insert("t_utc_ns".into(), json!(self.t_utc_ns));
        m.extend(self.body.clone());
        Value::Object(m)
    }
}

fn msg(topic: Topic, t: u64, a: Option<ClockAnchor>, body: Value) -> Message {
    Message {
        topic,
        t_mono_ns: t,
        t_utc_ns: a.map(|a| a.to_realtime_ns(t)),
        body: match body {
            Value::Object(m) => m,
            _ => Map::new(),
        },
    }
}

fn state_name(v: u8) -> &'static str {
    neat_runtime::State::from_raw(v).map_or("unknown", |s| s.name())
}

fn field_value(kind: Kind, raw: u64) -> Value {
    match kind {
        Kind::U => json!(raw),
        Kind::I => json!(raw as i64),
        Kind::F => json!(f32::from_bits(raw as u32)),
        Kind::Faults => json!(neat_runtime::Faults(raw as u32).to_string()),
        Kind::State => json!(state_name(raw as u8)),
    }
}

/// Every message of a recording, in time order (ties in topic order).
pub fn messages(r: &Recording) -> Vec<Message> {
    let mut out = Vec::with_capacity(r.ticks.len() * 2 + r.events.len() * 2);
    let mut last_seq = 0;
    for t in &r.ticks {
        let x = &t.rec;
        let state = state_name(x.state);
        out.push(msg(
            Topic::Telemetry,
            x.woke_ns,
            t.anchor,
            json!({
                "tick": x.tick,
                "deadline_mono_ns": x.deadline_ns,
                "woke_mono_ns": x.woke_ns,
                "wake_latency_us": x.wake_latency_ns() as f64 / 1e3,
                "compute_us": x.compute_ns() as f64 / 1e3,
                "speed_mps": x.speed_mps,
                "yaw_rate_radps": x.yaw_rate_rps,
                "desired_speed_mps": x.desired_speed_mps,
                "ctrl_steer_norm": x.ctrl_steer,
                "ctrl_throttle_norm": x.ctrl_throttle,
                "ctrl_brake_norm": x.ctrl_brake,
                "overruns": x.overruns,
                "fault_bits": x.faults.0,
                "faults": x.faults.to_string(),
                "state": state,
            }),
        ));
        out.push(msg(
            Topic::Actuation,
            x.tx_done_ns.max(x.woke_ns),
            t.anchor,
            json!({
                "steer_norm": x.steer,
                "throttle_norm": x.throttle,
                "brake_norm": x.brake,
                "limited": x.limited,
                "state": state,
            }),
        ));
        if x.perception_seq != 0 && x.perception_seq != last_seq {
            last_seq = x.perception_seq;
            let capture = x.woke_ns.saturating_sub(x.perception_age_ns);
            out.push(msg(
                Topic::Perception,
                capture,
                t.anchor,
                json!({
                    "seq": x.perception_seq,
                    "capture_mono_ns": capture,
                    "latency_ms": x.perception_latency_ns as f64 / 1e6,
                    "age_ms": x.perception_age_ns as f64 / 1e6,
                    "red_light": x.red_light,
                }),
            ));
        }
    }
    for e in &r.events {
        let ev = &e.ev.event;
        let args = &ev.args[..usize::from(ev.n).min(ev.args.len())];
        let mut fields = Map::new();
        if let Some(s) = &e.site {
            for (i, a) in args.iter().enumerate() {
                match s.fields.get(i) {
                    Some((name, kind)) => fields.insert(name.clone(), field_value(*kind, *a)),
                    None => fields.insert(format!("arg{i}"), json!(a)),
                };
            }
        }
        out.push(msg(
            Topic::Events,
            ev.ts_ns,
            e.anchor,
            json!({
                "level": e.site.as_ref().map_or("?".to_string(), |s| s.level.to_string()),
                "message": e.site.as_ref().map_or("", |s| s.message.as_str()),
                "text": e.ev.text,
                "callsite": ev.callsite,
                "fields": fields,
            }),
        ));
        let st = |i: usize| state_name(args.get(i).copied().unwrap_or(255) as u8);
        let ft =
            |i: usize| neat_runtime::Faults(args.get(i).copied().unwrap_or(0) as u32).to_string();
        let change = match ev.callsite {
            rtlog::id::STATE => Some(json!({
                "change": "state", "from": st(0), "to": st(1), "faults": ft(2), "previous_faults": "",
            })),
            rtlog::id::FAULTS => Some(json!({
                "change": "faults", "from": "", "to": "", "faults": ft(0), "previous_faults": ft(1),
            })),
            _ => None,
        };
        if let Some(body) = change {
            out.push(msg(Topic::State, ev.ts_ns, e.anchor, body));
        }
    }
    let anchor = r
        .ticks
        .iter()
        .find_map(|t| t.anchor)
        .or_else(|| r.events.iter().find_map(|e| e.anchor));
    for c in &r.can {
        out.push(can_message(c, anchor));
    }
    let order = |t: Topic| TOPICS.iter().position(|x| *x == t).unwrap_or(0);
    out.sort_by_key(|m| (m.t_mono_ns, order(m.topic)));
    out
}

/// One candump line as a `/neat/can` message: its wall-clock time on
/// CLOCK_MONOTONIC through `anchor` (without an anchor `t_mono_ns` is the
/// wall-clock time itself), the frame, and its signals where it is a valid
/// contract frame.
fn can_message(c: &neat_can::candump::LogRecord, anchor: Option<ClockAnchor>) -> Message {
    let utc_ns = c.t_us.saturating_mul(1000);
    let mono_ns = anchor.map_or(utc_ns, |a| {
        utc_ns
            .saturating_add(a.monotonic_ns)
            .saturating_sub(a.realtime_ns)
    });
    let mut body = Map::new();
    body.insert("iface".into(), json!(c.iface));
    match &c.event {
        neat_can::RxEvent::Frame(f) => {
            let data = &f.data()[..usize::from(f.len())];
            body.insert("id".into(), json!(f.id().raw()));
            body.insert("dlc".into(), json!(f.len()));
            body.insert(
                "data_hex".into(),
                json!(data.iter().map(|b| format!("{b:02X}")).collect::<String>()),
            );
            let name = neat_can::spec::message_for_id(f.id()).map_or("", |m| m.name);
            body.insert("name".into(), json!(name));
            match neat_can::codec::SignalValues::decode(f) {
                Ok(v) => {
                    let sig: Map<String, Value> = v
                        .iter()
                        .map(|(s, x)| (s.name.to_string(), json!(x)))
                        .collect();
                    body.insert("valid".into(), json!(true));
                    body.insert("signals".into(), Value::Object(sig));
                }
                Err(e) => {
                    body.insert("valid".into(), json!(false));
                    body.insert("error".into(), json!(e.to_string()));
                }
            }
        }
        other => {
            body.insert("valid".into(), json!(false));
            body.insert("error".into(), json!(format!("{other:?}")));
        }
    }
    Message {
        topic: Topic::Can,
        t_mono_ns: mono_ns,
        t_utc_ns: Some(utc_ns),
        body,
    }
}

/// Writes MCAP: one JSON-schema channel per topic, `log_time` UTC where
/// the anchor survived (else monotonic), a metadata record per file anchor.
pub fn write_mcap(r: &Recording, out: &Path) -> anyhow::Result<usize> {
    let file = std::fs::File::create(out).with_context(|| format!("--out {}", out.display()))?;
    let mut w = mcap::Writer::new(std::io::BufWriter::new(file))?;
    let mut ids = Vec::new();
    for t in TOPICS {
        let schema = serde_json::to_vec(&t.schema())?;
        let sid = w.add_schema(t.name().trim_start_matches('/'), "jsonschema", &schema)?;
        ids.push(w.add_channel(sid, t.name(), "json", &Default::default())?);
    }
    let msgs = messages(r);
    for (i, m) in msgs.iter().enumerate() {
        let ch = ids[TOPICS.iter().position(|t| *t == m.topic).unwrap_or(0)];
        let time = m.t_utc_ns.unwrap_or(m.t_mono_ns);
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i as u32,
                log_time: time,
                publish_time: time,
            },
            &serde_json::to_vec(&m.to_json())?,
        )?;
    }
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("writer".to_string(), "neat-rt log export".to_string());
    for (i, f) in r.files.iter().enumerate() {
        meta.insert(format!("file{i}"), f.display().to_string());
    }
    w.write_metadata(&mcap::records::Metadata {
        name: "neat-rt recording".into(),
        metadata: meta,
    })?;
    w.finish()?;
    Ok(msgs.len())
}

/// Writes JSON Lines: one object per message with its `topic`.
pub fn write_json(r: &Recording, out: &Path) -> anyhow::Result<usize> {
    let file = std::fs::File::create(out).with_context(|| format!("--out {}", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let msgs = messages(r);
    for m in &msgs {
        let mut v = m.to_json();
        if let Value::Object(o) = &mut v {
            o.insert("topic".into(), json!(m.topic.name()));
        }
        serde_json::to_writer(&mut w, &v)?;
        w.write_all(b"\n")?;
    }
    w.flush()?;
    Ok(msgs.len())
}

fn csv_num(v: f32) -> String {
    if v.is_finite() {
        v.to_string()
    } else {
        String::new()
    }
}

fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Columns of the per-tick CSV (units in the names; `_norm` is -1..1 or 0..1).
pub const CSV_TICK_COLUMNS: &str = "t_utc_s,t_mono_s,tick,wake_latency_us,compute_us,\
perception_seq,perception_age_ms,perception_latency_ms,red_light,speed_mps,yaw_rate_radps,\
desired_speed_mps,ctrl_steer_norm,ctrl_throttle_norm,ctrl_brake_norm,steer_norm,throttle_norm,\
brake_norm,limited,state,fault_bits,faults,overruns";

/// Writes CSV: one row per tick to `out`; with log events, one row per
/// event to `<out stem>.events.csv` next to it (or to `out` without ticks);
/// with a CAN log, one row per frame to `<out stem>.can.csv`.
pub fn write_csv(r: &Recording, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let events_path = if r.ticks.is_empty() {
        out.to_path_buf()
    } else {
        out.with_extension("events.csv")
    };
    let secs = |ns: u64| format!("{:.6}", ns as f64 * 1e-9);
    if !r.ticks.is_empty() {
        let mut w = std::io::BufWriter::new(
            std::fs::File::create(out).with_context(|| format!("--out {}", out.display()))?,
        );
        writeln!(w, "{CSV_TICK_COLUMNS}")?;
        for t in &r.ticks {
            let x = &t.rec;
            let utc = t
                .anchor
                .map_or(String::new(), |a| secs(a.to_realtime_ns(x.woke_ns)));
            writeln!(
                w,
                "{utc},{},{},{:.3},{:.3},{},{:.3},{:.3},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                secs(x.woke_ns),
                x.tick,
                x.wake_latency_ns() as f64 / 1e3,
                x.compute_ns() as f64 / 1e3,
                x.perception_seq,
                x.perception_age_ns as f64 / 1e6,
                x.perception_latency_ns as f64 / 1e6,
                u8::from(x.red_light),
                csv_num(x.speed_mps),
                csv_num(x.yaw_rate_rps),
                csv_num(x.desired_speed_mps),
                csv_num(x.ctrl_steer),
                csv_num(x.ctrl_throttle),
                csv_num(x.ctrl_brake),
                csv_num(x.steer),
                csv_num(x.throttle),
                csv_num(x.brake),
                u8::from(x.limited),
                state_name(x.state),
                x.faults.0,
                csv_text(&x.faults.to_string()),
                x.overruns,
            )?;
        }
        w.flush()?;
        written.push(out.to_path_buf());
    }
    if !r.events.is_empty() {
        let mut w = std::io::BufWriter::new(
            std::fs::File::create(&events_path)
                .with_context(|| format!("events CSV {}", events_path.display()))?,
        );
        writeln!(w, "t_utc_s,t_mono_s,level,callsite,text")?;
        for e in &r.events {
            let t = e.ev.event.ts_ns;
            let utc = e
                .anchor
                .map_or(String::new(), |a| secs(a.to_realtime_ns(t)));
            let level = e.site.as_ref().map_or('?', |s| s.level);
            writeln!(
                w,
                "{utc},{},{level},{},{}",
                secs(t),
                e.ev.event.callsite,
                csv_text(&e.ev.text)
            )?;
        }
        w.flush()?;
        written.push(events_path);
    }
    if !r.can.is_empty() {
        let can_path = out.with_extension("can.csv");
        let mut w = std::io::BufWriter::new(
            std::fs::File::create(&can_path)
                .with_context(|| format!("CAN CSV {}", can_path.display()))?,
        );
        writeln!(w, "t_utc_s,iface,id,name,dlc,data_hex")?;
        for c in &r.can {
            if let neat_can::RxEvent::Frame(f) = &c.event {
                let name = neat_can::spec::message_for_id(f.id()).map_or("", |m| m.name);
                let data: String = f.data()[..usize::from(f.len())]
                    .iter()
                    .map(|b| format!("{b:02X}"))
                    .collect();
                writeln!(
                    w,
                    "{:.6},{},{},{name},{},{data}",
                    c.t_us as f64 * 1e-6,
                    csv_text(&c.iface),
                    f.id().raw(),
                    f.len()
                )?;
            }
        }
        w.flush()?;
        written.push(can_path);
    }
    Ok(written)
}
