//! The simulated vehicle (`neat-plant`'s node) on its own thread.

use super::*;

// ------------------------------------------------------------------ vehicle

/// What the vehicle thread shares after every poll.
#[derive(Debug, Clone, Default)]
pub struct Snapshot {
    /// Scripted perception from the route geometry (None before the first poll).
    pub scripted: Option<ScriptedFrame>,
    /// The vehicle's pose (what the GNSS feed reports).
    pub state: Option<neat_plant::VehicleState>,
    /// State carried by the last valid actuation frame the vehicle received.
    pub runtime_state: Option<RuntimeState>,
    /// Vehicle speed, m/s.
    pub speed_mps: f64,
}

/// One plant sample (every poll).
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// Monotonic time, ns.
    pub t_ns: u64,
    pub lateral_m: f64,
    pub progress_m: f64,
    pub speed_mps: f64,
    pub to_stop_line_m: Option<f64>,
    pub light: Option<LightPhase>,
}

pub struct VehicleOut {
    pub samples: Vec<Sample>,
    pub tx_errors: u64,
    pub actuation_ok: u64,
}

/// Runs the node on `open`'s transport until `stop`, on a current-thread
/// tokio runtime (neat-plant's `run`).
pub fn drive_vehicle<T: CanTx, R: CanRx>(
    open: impl FnOnce() -> Result<(T, R), CanError>,
    mut node: VehicleNode,
    controls: &NodeControls,
    snapshot: &Mutex<Snapshot>,
    stop: &AtomicBool,
) -> VehicleOut {
    // The vehicle stands for an ECU with its own hard timing: real-time
    // priority (below the runtime's control task) where permitted, so that
    // its 20 ms messages stay punctual in a loaded guest. Refusal is a
    // warning; the bus-gap figures in the report show the punctuality.
    let _ = neat_runtime::rt::apply_realtime(
        &neat_runtime::rt::RtPolicy {
            fifo_priority: 70,
            cpu: None,
            mlockall: false,
        },
        "hil-vehicle",
    );
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");
    let mut samples = Vec::with_capacity(8192);
    rt.block_on(async {
        let (mut tx, mut rx) = open().expect("vehicle: open bus");
        let stop_fut = async {
            while !stop.load(Ordering::SeqCst) {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        };
        neat_plant::can::run(
            &mut node,
            controls,
            &mut tx,
            &mut rx,
            PLANT_POLL,
            || monotonic_ns() / 1000,
            stop_fut,
            |n| {
                let tr = n.plant().tracking();
                samples.push(Sample {
                    t_ns: monotonic_ns(),
                    lateral_m: tr.lateral_error_m,
                    progress_m: tr.progress_m,
                    speed_mps: tr.speed_mps,
                    to_stop_line_m: tr.to_stop_line_m,
                    light: tr.light,
                });
                let mut s = snapshot.lock().unwrap_or_else(|e| e.into_inner());
                s.scripted = Some(n.plant().scripted());
                s.state = Some(*n.plant().state());
                s.runtime_state = n.last_command().map(|c| c.state);
                s.speed_mps = tr.speed_mps;
            },
        )
        .await;
    });
    VehicleOut {
        samples,
        tx_errors: node.stats().tx_errors,
        actuation_ok: node.stats().actuation_ok,
    }
}
