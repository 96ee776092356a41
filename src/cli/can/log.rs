//! `neat-rt can`: received frames described, a bus summary, and candump logs decoded.

#[allow(unused_imports)]
use super::*;

pub(super) fn wall_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

pub(super) async fn send(
    iface: &str,
    v: SignalValues,
    count: u32,
    period: Duration,
    first: u8,
) -> Result<()> {
    let (mut tx, _rx) = socketcan_bus::open(&SocketCanConfig::new(iface))?;
    let mut tick = tokio::time::interval(period);
    for i in 0..count {
        tick.tick().await;
        let frame = v.encode(first.wrapping_add(i as u8) & 0x0F)?;
        tx.send(&frame)
            .await
            .with_context(|| format!("sending {frame} on {iface}"))?;
        println!("{iface} {frame}  {}", show(&SignalValues::decode(&frame)?));
    }
    Ok(())
}

pub(super) fn describe(inbox: &mut Inbox, ev: &RxEvent, now_us: u64) -> String {
    match ev {
        RxEvent::Frame(f) => {
            let decoded = SignalValues::decode(f).map(|v| show(&v));
            let e2e = match inbox.on_frame(f, now_us) {
                Ok((_, status)) => format!("E2E {status:?}"),
                Err(e) => format!("E2E error: {e}"),
            };
            match decoded {
                Ok(text) => format!("{f}  {text}  [{e2e}]"),
                Err(e) => format!("{f}  error: {e}"),
            }
        }
        RxEvent::Error(e) => format!("ERROR FRAME {}", inbox.on_error_frame(*e)),
    }
}

pub(super) fn summary(inbox: &Inbox) {
    for m in MESSAGES {
        if let Some(r) = inbox.receiver(m) {
            let c = r.counters();
            println!(
                "{:<22} {:?}: ok {} lost {} repeated {} jumps {} crc {} dlc {} id-format {} range {} timeouts {}",
                m.name,
                r.health(),
                c.ok,
                c.lost,
                c.repeated,
                c.jumps,
                c.crc_errors,
                c.wrong_dlc,
                c.id_format,
                c.out_of_range,
                c.timeouts
            );
        }
    }
    let b = inbox.bus_counters();
    println!(
        "bus: unknown IDs {} error frames {} bus-off {}",
        b.unknown_id, b.error_frames, b.bus_off
    );
}

pub(super) fn decode_log(path: &std::path::Path, quiet: bool) -> Result<()> {
    let name = path.display();
    let mut recs = open_log_file(path)?.peekable();
    let first_us = match recs.peek() {
        Some(Ok(r)) => r.t_us,
        Some(Err(_)) => 0,
        None => bail!("candump log {name} has no frames"),
    };
    let mut inbox = Inbox::all(E2eConfig::default(), first_us);
    for r in recs {
        let r = r.with_context(|| format!("candump log {name}"))?;
        let line = describe(&mut inbox, &r.event, r.t_us);
        let timeout = inbox.poll(r.t_us).err();
        if !quiet {
            println!(
                "({}.{:06}) {} {line}",
                r.t_us / 1_000_000,
                r.t_us % 1_000_000,
                r.iface
            );
            if let Some(e) = timeout {
                println!("    {e}");
            }
        }
    }
    summary(&inbox);
    Ok(())
}

pub(super) async fn monitor(
    iface: &str,
    duration: Option<Duration>,
    record: Option<PathBuf>,
) -> Result<()> {
    let (_tx, mut rx) = socketcan_bus::open(&SocketCanConfig::new(iface))?;
    let start = Instant::now();
    let mono_us = || start.elapsed().as_micros() as u64;
    let mut inbox = Inbox::all(E2eConfig::default(), 0);
    let mut writer = record.as_deref().map(CandumpWriter::create).transpose()?;
    let deadline = duration.map(|d| tokio::time::Instant::now() + d);
    loop {
        let next = async {
            match deadline {
                Some(d) => tokio::time::timeout_at(d, rx.recv()).await.ok(),
                None => Some(rx.recv().await),
            }
        };
        let ev = tokio::select! {
            r = next => match r { Some(r) => r, None => break },
            _ = tokio::signal::ctrl_c() => break,
        };
        let now = mono_us();
        match ev {
            Ok(ev) => {
                let t = wall_us();
                println!(
                    "({}.{:06}) {iface} {}",
                    t / 1_000_000,
                    t % 1_000_000,
                    describe(&mut inbox, &ev, now)
                );
                if let Some(w) = writer.as_mut() {
                    w.write(&LogRecord {
                        t_us: t,
                        iface: iface.to_string(),
                        event: ev,
                    })?;
                }
            }
            Err(e) => println!("{iface}: {e}"),
        }
        if let Err(e) = inbox.poll(now) {
            println!("    {e}");
        }
    }
    if let Some(w) = writer {
        w.finish()?;
    }
    summary(&inbox);
    Ok(())
}
