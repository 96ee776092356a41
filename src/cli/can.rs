//! `neat-rt can`: a small cansend/candump that speaks the NEAT DBC.
//!
//! Messages and signals are named as in `can/neat.dbc` (case-insensitive; the
//! `NEAT_` message prefix and the three-letter signal prefix may be left out,
//! so `actuation steer=0.1` means `NEAT_Actuation ACT_Steer=0.1`).

use super::args;
use anyhow::{bail, Context, Result};
use neat_can::candump::{open_log_file, CandumpWriter, LogRecord};
use neat_can::codec::SignalValues;
use neat_can::e2e::{E2eConfig, Inbox};
use neat_can::socketcan_bus::{self, SocketCanConfig};
use neat_can::spec::{message_by_name, MessageSpec, SignalRole, DBC_TEXT, MESSAGES};
use neat_can::{CanError, CanFrame, CanId, CanRx, CanTx, RxEvent};
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

mod log;
use log::*;

/// Subcommands of `neat-rt can`.
#[derive(clap::Subcommand)]
pub enum Args {
    /// List the contract's messages and signals (IDs, cycle times, scaling, ranges).
    List,
    /// Print the DBC file (the single source of truth).
    Dbc,
    /// Encode one message with E2E protection and print it as ID#DATA (no bus needed).
    Encode {
        /// Message name, e.g. `actuation` or `NEAT_Actuation`.
        message: String,
        /// Signal values, `NAME=VALUE` (unset data signals are 0).
        signals: Vec<String>,
        /// Alive counter, 0..=15.
        #[arg(long, default_value_t = 0)]
        counter: u8,
    },
    /// Send a message by name on a SocketCAN interface (counter advances per frame).
    Send {
        /// Interface, e.g. `vcan0`.
        #[arg(long, short)]
        iface: String,
        /// Message name.
        message: String,
        /// Signal values, `NAME=VALUE`.
        signals: Vec<String>,
        /// Frames to send.
        #[arg(long, default_value_t = 1)]
        count: u32,
        /// Period between frames, ms (default: the DBC cycle time).
        #[arg(long)]
        period_ms: Option<u64>,
        /// Alive counter of the first frame.
        #[arg(long, default_value_t = 0)]
        counter: u8,
    },
    /// Decode frames given as ID#DATA, or a candump log with E2E checks.
    Decode {
        /// Frames in cansend spelling, e.g. `120#7B203CF688130000`.
        frames: Vec<String>,
        /// A candump log (`candump -l` format) to decode instead.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Only print the E2E summary of a log.
        #[arg(long)]
        quiet: bool,
    },
    /// Receive, decode and E2E-check traffic on a SocketCAN interface.
    Monitor {
        /// Interface, e.g. `vcan0`.
        #[arg(long, short)]
        iface: String,
        /// Stop after this many seconds (default: run until interrupted).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Also record everything to this candump log.
        #[arg(long)]
        record: Option<PathBuf>,
    },
}

/// Runs `neat-rt can`.
pub fn run(args: Args) -> Result<()> {
    match args {
        Args::List => {
            list();
            Ok(())
        }
        Args::Dbc => {
            print!("{DBC_TEXT}");
            Ok(())
        }
        Args::Encode {
            message,
            signals,
            counter,
        } => {
            let v = values(&message, &signals)?;
            println!("{}", v.encode(check_counter(counter)?)?);
            Ok(())
        }
        Args::Send {
            iface,
            message,
            signals,
            count,
            period_ms,
            counter,
        } => {
            let v = values(&message, &signals)?;
            if count == 0 {
                bail!("--count must be >= 1");
            }
            // Checked before the bus is opened: the frame must encode.
            v.encode(check_counter(counter)?)?;
            let period = args::period_ms(
                "--period-ms",
                period_ms.unwrap_or(u64::from(v.spec.cycle_ms)),
            )?;
            runtime()?.block_on(send(&iface, v, count, period, counter))
        }
        Args::Decode { frames, log, quiet } => match log {
            Some(p) => decode_log(&p, quiet),
            None => {
                if frames.is_empty() {
                    bail!("give frames as ID#DATA or --log FILE");
                }
                for f in &frames {
                    let frame = parse_frame(f)?;
                    match SignalValues::decode(&frame) {
                        Ok(v) => println!("{frame}  {}", show(&v)),
                        Err(e) => println!("{frame}  error: {e}"),
                    }
                }
                Ok(())
            }
        },
        Args::Monitor {
            iface,
            duration_s,
            record,
        } => {
            let duration = duration_s
                .map(|d| args::duration_s("--duration-s", d))
                .transpose()?;
            runtime()?.block_on(monitor(&iface, duration, record))
        }
    }
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

fn check_counter(c: u8) -> Result<u8> {
    if c > 15 {
        bail!("--counter must be in 0..=15 (4-bit alive counter), got {c}");
    }
    Ok(c)
}

fn list() {
    for m in MESSAGES {
        println!(
            "{:#05x} {:<22} DLC {} from {:<7} {:>4} ms {}  E2E data ID {:#06x}",
            m.id,
            m.name,
            m.dlc,
            m.sender.name(),
            m.cycle_ms,
            m.send_type.label(),
            m.data_id
        );
        for s in m.signals {
            let role = match s.role {
                SignalRole::Crc => " (E2E CRC)",
                SignalRole::Counter => " (E2E alive counter)",
                SignalRole::Data => "",
            };
            println!(
                "    {:<24} {:>2}|{:<2}@1{} ({},{}) [{}|{}] {:?}{role}",
                s.name,
                s.start_bit,
                s.len,
                if s.signed { '-' } else { '+' },
                s.scale,
                s.offset,
                s.min,
                s.max,
                s.unit
            );
        }
    }
}

/// Matches a user-given signal name against a DBC name, with or without the
/// three-letter message prefix (`ACT_`).
fn signal_index(spec: &'static MessageSpec, name: &str) -> Result<usize> {
    let found = spec.signals.iter().position(|s| {
        s.name.eq_ignore_ascii_case(name)
            || s.name
                .split_once('_')
                .is_some_and(|(_, short)| short.eq_ignore_ascii_case(name))
    });
    match found {
        Some(i) => Ok(i),
        None => Err(CanError::UnknownSignal {
            message: spec.name,
            signal: name.to_string(),
        })
        .with_context(|| {
            let names: Vec<&str> = spec.signals[2..].iter().map(|s| s.name).collect();
            format!("signals of {}: {}", spec.name, names.join(", "))
        }),
    }
}

fn values(message: &str, assignments: &[String]) -> Result<SignalValues> {
    // Exact DBC name (with or without `NEAT_`), else a unique part of one.
    let lower = message.to_ascii_lowercase();
    let mut partial = MESSAGES
        .iter()
        .filter(|m| !lower.is_empty() && m.name.to_ascii_lowercase().contains(&lower));
    let spec = match (message_by_name(message), partial.next(), partial.next()) {
        (Ok(m), _, _) => Ok(m),
        (Err(_), Some(m), None) => Ok(*m),
        (Err(e), _, _) => Err(e),
    };
    let spec = spec.with_context(|| {
        let names: Vec<&str> = MESSAGES.iter().map(|m| m.name).collect();
        format!("messages: {}", names.join(", "))
    })?;
    let mut v = SignalValues::zeroed(spec);
    for a in assignments {
        let (name, value) = a
            .split_once('=')
            .with_context(|| format!("signal value `{a}` must be NAME=VALUE"))?;
        let i = signal_index(spec, name.trim())?;
        let s = &spec.signals[i];
        if s.role != SignalRole::Data {
            bail!(
                "{} is set by the E2E protection (use --counter for the counter)",
                s.name
            );
        }
        let value = value.trim();
        let x: f64 = match s.values.iter().find(|(_, l)| l.eq_ignore_ascii_case(value)) {
            Some((raw, _)) => *raw as f64,
            None => value.parse().with_context(|| {
                format!(
                    "value of {} must be a number or a value-table label, got `{value}`",
                    s.name
                )
            })?,
        };
        v.values[i] = x;
    }
    Ok(v)
}

fn parse_frame(text: &str) -> Result<CanFrame> {
    let (id, data) = text
        .split_once('#')
        .with_context(|| format!("frame `{text}` must be ID#DATA"))?;
    // Only ASCII hex digits from here on, so byte offsets are char boundaries
    // (and `from_str_radix` sees no sign).
    let hex = |s: &str| s.bytes().all(|b| b.is_ascii_hexdigit());
    if !hex(id) {
        bail!("frame `{text}`: ID is not hex");
    }
    if !hex(data) {
        bail!("frame `{text}`: data is not hex");
    }
    let raw =
        u32::from_str_radix(id, 16).with_context(|| format!("frame `{text}`: ID is not hex"))?;
    let id = match id.len() {
        3 => CanId::standard(raw)?,
        8 => CanId::extended(raw)?,
        _ => bail!("frame `{text}`: ID must have 3 (standard) or 8 (extended) hex digits"),
    };
    if data.len() % 2 != 0 || data.len() > 16 {
        bail!("frame `{text}`: data must be 0..8 bytes as pairs of hex digits");
    }
    let bytes = (0..data.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&data[i..i + 2], 16))
        .collect::<Result<Vec<u8>, _>>()
        .with_context(|| format!("frame `{text}`: data is not hex"))?;
    Ok(CanFrame::new(id, &bytes)?)
}

fn show(v: &SignalValues) -> String {
    let mut out = v.spec.name.to_string();
    for (s, x) in v.iter() {
        let label = s
            .values
            .iter()
            .find(|(r, _)| *r as f64 == x)
            .map(|(_, l)| *l);
        match (label, s.unit) {
            (Some(l), _) => out.push_str(&format!(" {}={l}", s.name)),
            (None, "") => out.push_str(&format!(" {}={x}", s.name)),
            (None, u) => out.push_str(&format!(" {}={x} {u}", s.name)),
        }
    }
    out
}
