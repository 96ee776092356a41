//! What a scenario produced, and the checks and reports on it.

use super::*;

/// What a scenario produced.
pub struct Outcome {
    pub name: &'static str,
    pub log: BusLog,
    pub summary: Option<RunSummary>,
    pub telemetry: Vec<TickRecord>,
    pub samples: Vec<Sample>,
    pub marks: HashMap<&'static str, (u64, u64)>,
    /// Realtime minus monotonic, µs.
    pub offset_us: i64,
    pub perc_last_good_capture_ns: u64,
    pub perc_first_bad_ns: u64,
    /// Good results stamped with a camera exposure time.
    pub perc_exposures: u64,
    /// (result sequence number, exposure time ns) of those results.
    pub perc_exposure_log: Vec<(u64, u64)>,
    pub child_exit: Option<std::process::ExitStatus>,
    pub child_output: String,
    pub vehicle_tx_errors: u64,
    pub vehicle_actuation_ok: u64,
    /// UTC time of the last fix the GNSS feed wrote, µs (0: no feed).
    pub gnss_last_fix_us: u64,
}

impl Outcome {
    /// Bus time of a mark.
    pub fn mark_us(&self, name: &str) -> u64 {
        self.marks
            .get(name)
            .unwrap_or_else(|| panic!("{}: no mark `{name}`", self.name))
            .1
    }

    /// Monotonic ns -> bus time µs.
    pub fn to_bus_us(&self, mono_ns: u64) -> u64 {
        ((mono_ns / 1000) as i64 + self.offset_us) as u64
    }

    /// Prints the run's timing health (overruns, wake-up latency).
    pub fn report_timing(&self) {
        if let Some(s) = &self.summary {
            let [min, p50, p99, _, max] = s.wake_latency.percentiles();
            report(&format!(
                "{}: ticks {} overruns {} wake-up latency us min {:.0} p50 {:.0} p99 {:.0} max {:.0}; frames sent {} tx errors {} rx dropped {} perception {} results; fifo={}; vehicle accepted {} actuation frames",
                self.name,
                s.control.ticks,
                s.control.overruns,
                min as f64 / 1e3,
                p50 as f64 / 1e3,
                p99 as f64 / 1e3,
                max as f64 / 1e3,
                s.frames_sent,
                s.tx_errors,
                s.rx_dropped,
                s.perception_frames,
                s.control.granted.fifo,
                self.vehicle_actuation_ok,
            ));
            report(&format!(
                "{}: faults seen {}; final state {:?}",
                self.name, s.faults_seen, s.final_state
            ));
        }
        // Input punctuality on the bus: the vehicle's 20 ms messages.
        let gap = |id: u16| {
            let t: Vec<u64> = self.log.with_id(id).map(|f| f.t_us).collect();
            // Saturating: the capture clock (CLOCK_REALTIME in candump) may
            // step back in the guest; a report must not panic on it.
            t.windows(2)
                .map(|w| w[1].saturating_sub(w[0]))
                .max()
                .unwrap_or(0)
        };
        let (a, b) = self.log.span_us();
        report(&format!(
            "{}: bus log {:.1} s, {} frames; largest gap speed {:.1} ms, heartbeat {:.1} ms, actuation {:.1} ms (includes injected silences); status changes: {}",
            self.name,
            b.saturating_sub(a) as f64 * 1e-6,
            self.log.frames.len(),
            gap(VEHICLE_SPEED.id) as f64 / 1e3,
            gap(DRIVER_HEARTBEAT.id) as f64 / 1e3,
            gap(ACTUATION.id) as f64 / 1e3,
            self.fault_changes(8)
        ));
    }

    /// The precondition (engaged and healthy until the injection, or for the
    /// whole closed-loop run) broken, from telemetry: any fault before the
    /// `quiet_until` mark. Without injection only the guest's scheduling
    /// explains one (inputs seen late by the runtime's I/O thread, a stale
    /// perception result, an overrun); the runtime then rightly safe-stops.
    /// A runtime that faulted by itself would fail every attempt, reported.
    pub fn runtime_stall(&self, quiet_until: Option<&str>) -> Option<String> {
        let from = self.marks.get("engaged")?.0;
        let until = quiet_until
            .and_then(|m| self.marks.get(m).map(|x| x.0))
            .unwrap_or(u64::MAX);
        let r = self.telemetry.iter().find(|r| {
            r.woke_ns > from
                && r.woke_ns < until
                && Faults(r.faults.0 & !Faults::SHUTDOWN.0) != Faults::NONE
        })?;
        Some(format!(
            "fault before the injection, tick at {:+.2} s after engaging: faults {}, perception result {:.1} ms old, {} overruns so far, wake-up {:.1} ms late",
            (r.woke_ns - from) as f64 * 1e-9,
            r.faults,
            r.perception_age_ns as f64 / 1e6,
            r.overruns,
            r.woke_ns.saturating_sub(r.deadline_ns) as f64 / 1e6
        ))
    }

    /// The runtime's own word on the bus, for a runtime without in-process
    /// telemetry (the child process): an actuation frame in SafeStop after it
    /// first engaged and before `quiet_until` (the injection) means it
    /// faulted by itself before the injection, as `runtime_stall` sees in
    /// telemetry. Only for scenarios with an injection mark.
    pub fn bus_stall(&self, quiet_until: Option<&str>) -> Option<String> {
        let until = self.marks.get(quiet_until?).map_or(u64::MAX, |x| x.1);
        let acts = self.log.actuations();
        let engaged = acts
            .iter()
            .find(|(_, a)| a.state == RuntimeState::Engaged)?
            .0;
        let (t, _) = acts
            .iter()
            .find(|(t, a)| *t > engaged && *t < until && a.state == RuntimeState::SafeStop)?;
        Some(format!(
            "runtime in SafeStop before the injection, {:+.2} s after first engaging (bus)",
            (*t - engaged) as f64 * 1e-6
        ))
    }

    /// The largest silence of frames `id` within `[from_us, until_us]` and
    /// where it ended.
    pub fn largest_gap(&self, id: u16, from_us: u64, until_us: u64) -> Option<(u64, u64)> {
        let t: Vec<u64> = self
            .log
            .with_id(id)
            .map(|f| f.t_us)
            .filter(|t| *t >= from_us && *t <= until_us)
            .collect();
        t.windows(2)
            .map(|w| (w[1].saturating_sub(w[0]), w[1]))
            .max()
    }

    /// The first `n` changes of state or fault set in the status frames, relative
    /// to engagement (or the log start).
    pub fn fault_changes(&self, n: usize) -> String {
        let t0 = self
            .marks
            .get("engaged")
            .map(|m| m.1)
            .unwrap_or(self.log.span_us().0);
        let mut out = String::new();
        let mut last = None;
        let mut k = 0;
        for (t, st) in self.log.statuses() {
            if last != Some((st.fault_bits, st.state)) {
                last = Some((st.fault_bits, st.state));
                if k < n {
                    out.push_str(&format!(
                        "[{:+.2} s {:?} {}] ",
                        (t as f64 - t0 as f64) * 1e-6,
                        st.state,
                        Faults(u32::from(st.fault_bits))
                    ));
                }
                k += 1;
            }
        }
        out
    }

    /// Asserts no panic, a full run, and frames on the bus from before `t_us`.
    pub fn assert_sane(&self, covers_from_us: u64) {
        assert_eq!(
            PANICS.load(Ordering::SeqCst),
            0,
            "{}: a thread panicked",
            self.name
        );
        if let Some(s) = &self.summary {
            assert!(
                s.control.ticks >= 3,
                "{}: control task ran {} ticks",
                self.name,
                s.control.ticks
            );
        }
        let (a, b) = self.log.span_us();
        assert!(
            a < covers_from_us && b > covers_from_us,
            "{}: bus log ({a}..{b}) does not cover {covers_from_us}",
            self.name
        );
    }

    /// Checks one fault: safe stop within the contract of `detect_us` and
    /// `fault` named in the next status frame. Returns the reaction, µs.
    pub fn check_fault(&self, what: &str, detect_us: u64, fault: Faults) -> u64 {
        self.check_fault_within(what, detect_us, fault, CONTRACT_US)
    }

    /// [`check_fault`](Self::check_fault) with the reaction bound
    /// `bound_us` (at most the contract's two periods).
    pub fn check_fault_within(
        &self,
        what: &str,
        detect_us: u64,
        fault: Faults,
        bound_us: u64,
    ) -> u64 {
        self.assert_sane(detect_us);
        let (t_ss, a) = self
            .log
            .first_safe_stop_after(detect_us.saturating_sub(CONTRACT_US))
            .unwrap_or_else(|| panic!("{what}: no safe-stop actuation frame on the bus"));
        assert!(
            t_ss >= detect_us,
            "{what}: safe stop at {t_ss} before the fault was detectable at {detect_us} (other cause?)"
        );
        let reaction = t_ss - detect_us;
        let (t_st, st) = self
            .log
            .status_after(t_ss)
            .unwrap_or_else(|| panic!("{what}: no status frame after the safe stop"));
        let named = Faults(u32::from(st.fault_bits));
        report(&format!(
            "{what}: reaction {:.1} ms (detectable -> first safe-stop frame: throttle {}, brake {:.2}); status {:.1} ms later names {named}",
            reaction as f64 / 1e3,
            a.throttle,
            a.brake,
            (t_st - t_ss) as f64 / 1e3
        ));
        self.report_timing();
        assert!(
            reaction <= bound_us.min(CONTRACT_US),
            "{what}: reaction {:.1} ms exceeds {:.1} ms",
            reaction as f64 / 1e3,
            bound_us.min(CONTRACT_US) as f64 / 1e3
        );
        assert!(
            named.contains(fault),
            "{what}: status frame faults {named} lack {fault}"
        );
        assert_eq!(st.state, RuntimeState::SafeStop, "{what}: status state");
        reaction
    }
}
