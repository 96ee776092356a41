//! The bus under test, its recorder (candump or an in-process tap) and the
//! recorded traffic.

use super::*;

// ------------------------------------------------------------------ transport

/// The bus under test.
#[derive(Clone)]
pub enum Bus {
    /// A SocketCAN interface (vcan in the guest).
    Vcan(String),
    /// The in-process virtual bus (development without vcan).
    Virtual(VirtualBus),
}

impl Bus {
    pub fn from_env() -> Self {
        match std::env::var("NEAT_HIL_TRANSPORT").as_deref() {
            Ok("virtual") => Bus::Virtual(VirtualBus::new(4096)),
            _ => Bus::Vcan(std::env::var("NEAT_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into())),
        }
    }

    /// Takes the interface down or up.
    pub fn set_up(&self, up: bool) {
        match self {
            Bus::Vcan(iface) => {
                let st = Command::new("ip")
                    .args(["link", "set", iface, if up { "up" } else { "down" }])
                    .status()
                    .expect("run `ip link set`");
                assert!(st.success(), "ip link set {iface} up={up}: {st}");
            }
            Bus::Virtual(b) => b.set_up(up),
        }
    }
}

/// One recorded frame: bus time (realtime µs) and the frame.
#[derive(Debug, Clone, Copy)]
pub struct BusFrame {
    pub t_us: u64,
    pub frame: CanFrame,
}

/// Records every frame on the bus with its bus time.
pub enum Recorder {
    Candump {
        child: Child,
        path: PathBuf,
    },
    Tap {
        stop: Arc<AtomicBool>,
        handle: std::thread::JoinHandle<Vec<BusFrame>>,
    },
}

impl Recorder {
    pub fn start(bus: &Bus, dir: &Path) -> Self {
        match bus {
            Bus::Vcan(iface) => {
                let path = dir.join("candump.log");
                let out = std::fs::File::create(&path).expect("create candump log");
                // -L: log format on stdout (kernel timestamps); -D: keep
                // running while the interface is down.
                let child = Command::new("candump")
                    .args(["-L", "-D", iface])
                    .stdout(Stdio::from(out))
                    .stderr(Stdio::null())
                    .spawn()
                    .expect("start candump (can-utils)");
                // No readiness signal: give it time to open its socket. The
                // analyses check that the log covers the fault window.
                std::thread::sleep(Duration::from_millis(300));
                Recorder::Candump { child, path }
            }
            Bus::Virtual(b) => {
                let (_tx, mut rx) = b.open(&[], false);
                let stop = Arc::new(AtomicBool::new(false));
                let s2 = stop.clone();
                let handle = std::thread::spawn(move || {
                    let mut v = Vec::new();
                    while !s2.load(Ordering::SeqCst) {
                        while let Some(ev) = rx.try_recv() {
                            if let Ok(RxEvent::Frame(f)) = ev {
                                v.push(BusFrame {
                                    t_us: realtime_us(),
                                    frame: f,
                                });
                            }
                        }
                        std::thread::sleep(Duration::from_micros(500));
                    }
                    v
                });
                Recorder::Tap { stop, handle }
            }
        }
    }

    pub fn finish(self) -> BusLog {
        match self {
            Recorder::Candump { mut child, path } => {
                // SIGTERM (not SIGKILL) so candump flushes its output.
                let _ = Command::new("kill")
                    .args(["-TERM", &child.id().to_string()])
                    .status();
                let _ = child.wait();
                let f = std::fs::File::open(&path).expect("open candump log");
                let recs = neat_can::candump::read_log(std::io::BufReader::new(f))
                    .expect("parse candump log");
                BusLog {
                    frames: recs
                        .into_iter()
                        .filter_map(|r| match r.event {
                            RxEvent::Frame(frame) => Some(BusFrame {
                                t_us: r.t_us,
                                frame,
                            }),
                            _ => None,
                        })
                        .collect(),
                }
            }
            Recorder::Tap { stop, handle } => {
                stop.store(true, Ordering::SeqCst);
                BusLog {
                    frames: handle.join().expect("recorder thread"),
                }
            }
        }
    }
}

/// The recorded bus traffic of one run, in bus-time order.
pub struct BusLog {
    pub frames: Vec<BusFrame>,
}

impl BusLog {
    pub fn with_id(&self, id: u16) -> impl Iterator<Item = &BusFrame> + '_ {
        self.frames
            .iter()
            .filter(move |f| f.frame.id().raw() == u32::from(id))
    }

    /// Decoded actuation frames.
    pub fn actuations(&self) -> Vec<(u64, ActuationMsg)> {
        self.with_id(ACTUATION.id)
            .filter_map(|f| Some((f.t_us, neat_can::decode::<ActuationMsg>(&f.frame).ok()?.0)))
            .collect()
    }

    /// Decoded status frames.
    pub fn statuses(&self) -> Vec<(u64, RuntimeStatus)> {
        self.with_id(RUNTIME_STATUS.id)
            .filter_map(|f| Some((f.t_us, neat_can::decode::<RuntimeStatus>(&f.frame).ok()?.0)))
            .collect()
    }

    /// The first safe-stop actuation frame (SafeStop, throttle 0, brake > 0)
    /// at or after `t_us`.
    pub fn first_safe_stop_after(&self, t_us: u64) -> Option<(u64, ActuationMsg)> {
        self.actuations()
            .into_iter()
            .find(|(t, a)| *t >= t_us && is_safe_stop(a))
    }

    /// The first status frame at or after `t_us`.
    pub fn status_after(&self, t_us: u64) -> Option<(u64, RuntimeStatus)> {
        self.statuses().into_iter().find(|(t, _)| *t >= t_us)
    }

    /// Bus time of the last frame with `id` before `t_us`.
    pub fn last_before(&self, id: u16, t_us: u64) -> Option<u64> {
        self.with_id(id)
            .filter(|f| f.t_us < t_us)
            .map(|f| f.t_us)
            .last()
    }

    pub fn span_us(&self) -> (u64, u64) {
        (
            self.frames.first().map_or(0, |f| f.t_us),
            self.frames.last().map_or(0, |f| f.t_us),
        )
    }
}

pub fn is_safe_stop(a: &ActuationMsg) -> bool {
    a.state == RuntimeState::SafeStop && a.throttle == 0.0 && a.brake > 0.0
}

/// The alive counter of a frame (the low nibble of byte 1 for every message
/// of can/neat.dbc), read without checking the CRC.
pub fn counter_of(f: &CanFrame) -> u8 {
    f.data()[1] & 0x0F
}
