//! The supervisor on the transmit path: a state machine and actuation limits,
//! separate from the controller (panda-style). Every command sent on the bus
//! passes through [`Supervisor::update`]; whatever the controller asks, the
//! output obeys absolute limits, a per-tick steer rate limit and "throttle and
//! brake never both non-zero", and any fault ends in a safe stop (fail closed).
//!
//! States: `Init -> Standby -> Engaged -> SafeStop`.
//! - `Init`: inputs not yet seen healthy; commands are zero.
//! - `Standby`: healthy, not engaged; commands are zero (the vehicle ignores
//!   them), the controller's integrators are frozen.
//! - `Engaged`: commands are the controller's, limited.
//! - `SafeStop`: throttle 0, brake ramped up to `safe_stop_brake`, steer rate
//!   limited towards 0, integrators frozen. Latched: it is left for `Engaged`
//!   only when faults are clear and a *new* engage request (rising edge)
//!   arrives, or for `Standby` when faults are clear and the driver no longer
//!   requests engagement.
//! - Driver override (brake pedal or steering) disengages at once to `Standby`
//!   from `Engaged` or `SafeStop`: the driver has the vehicle.
//! - `Fault` (the wire's latched fault state) is never entered here; a
//!   supervisor in it stays there and brakes as in `SafeStop`.
//!
//! The state is the wire's [`RuntimeState`] and every output command an
//! [`Actuation`] carrying it, so what is sent is what was decided.

use crate::faults::Faults;
use neat_models::check::{check_keys, Rule};
use serde::{Deserialize, Serialize};

/// The runtime state: the bus contract's [`RuntimeState`], sent in the
/// actuation and status frames. The supervisor moves between `Init`,
/// `Standby`, `Engaged` and `SafeStop`; it never enters `Fault` on its own.
pub type State = RuntimeState;

/// An actuation command (steer in [-1, 1], throttle and brake in [0, 1])
/// with the runtime state it was computed in: the bus contract's type, sent
/// as `NEAT_Actuation`.
pub use neat_can::codec::{Actuation, RuntimeState};

/// Limits of the supervisor, per control tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Absolute steer limit, |steer| <= this (normalised, (0, 1]).
    #[serde(serialize_with = "crate::config::f32_shortest")]
    pub max_steer: f32,
    /// Largest steer change per control tick while engaged (normalised, > 0).
    #[serde(serialize_with = "crate::config::f32_shortest")]
    pub max_steer_delta_per_tick: f32,
    /// Absolute throttle limit ((0, 1]).
    #[serde(serialize_with = "crate::config::f32_shortest")]
    pub max_throttle: f32,
    /// Absolute brake limit while engaged ((0, 1]).
    #[serde(serialize_with = "crate::config::f32_shortest")]
    pub max_brake: f32,
    /// Brake level a safe stop ramps to ((0, 1]).
    #[serde(serialize_with = "crate::config::f32_shortest")]
    pub safe_stop_brake: f32,
    /// Brake increase per tick during a safe stop (> 0).
    #[serde(serialize_with = "crate::config::f32_shortest")]
    pub safe_stop_brake_ramp_per_tick: f32,
    /// Steer change per tick towards 0 during a safe stop (> 0).
    #[serde(serialize_with = "crate::config::f32_shortest")]
    pub safe_stop_steer_delta_per_tick: f32,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            max_steer: 1.0,
            max_steer_delta_per_tick: 0.1,
            max_throttle: 0.75,
            max_brake: 1.0,
            safe_stop_brake: 0.6,
            safe_stop_brake_ramp_per_tick: 0.2,
            safe_stop_steer_delta_per_tick: 0.05,
        }
    }
}

/// A usable limit: finite and in (0, 1].
fn in_unit(v: f32) -> bool {
    Rule::UnitOpenBelow.holds(f64::from(v))
}

/// A field of [`SupervisorConfig`] holding an unusable value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("config field `supervisor.{field}` = {value}: {reason}")]
pub struct SupervisorConfigError {
    /// Field name.
    pub field: &'static str,
    /// Value found.
    pub value: f32,
    /// Why it is refused.
    pub reason: &'static str,
}

impl SupervisorConfig {
    /// Checks every limit is finite and in its range.
    pub fn validate(&self) -> Result<(), SupervisorConfigError> {
        check_keys(
            &[
                ("max_steer", self.max_steer, Rule::UnitOpenBelow),
                ("max_throttle", self.max_throttle, Rule::UnitOpenBelow),
                ("max_brake", self.max_brake, Rule::UnitOpenBelow),
                ("safe_stop_brake", self.safe_stop_brake, Rule::UnitOpenBelow),
                (
                    "max_steer_delta_per_tick",
                    self.max_steer_delta_per_tick,
                    Rule::UnitOpenBelow,
                ),
                (
                    "safe_stop_brake_ramp_per_tick",
                    self.safe_stop_brake_ramp_per_tick,
                    Rule::UnitOpenBelow,
                ),
                (
                    "safe_stop_steer_delta_per_tick",
                    self.safe_stop_steer_delta_per_tick,
                    Rule::UnitOpenBelow,
                ),
            ],
            |field, value, reason| SupervisorConfigError {
                field,
                value,
                reason,
            },
        )?;
        if self.safe_stop_brake > self.max_brake {
            return Err(SupervisorConfigError {
                field: "safe_stop_brake",
                value: self.safe_stop_brake,
                reason: "must not exceed max_brake",
            });
        }
        Ok(())
    }

    /// This config with every unusable limit replaced by its fail-closed
    /// value: no throttle, no steering authority, full brake, at once.
    /// Validated configs come back unchanged; a caller that skipped
    /// [`validate`](Self::validate) gets a vehicle that stays stopped instead
    /// of a panic in the control loop (`f32::clamp` with a NaN bound).
    pub fn fail_closed(self) -> Self {
        let or = |v: f32, closed: f32| if in_unit(v) { v } else { closed };
        let max_brake = or(self.max_brake, 1.0);
        Self {
            max_steer: or(self.max_steer, 0.0),
            max_steer_delta_per_tick: or(self.max_steer_delta_per_tick, 0.0),
            max_throttle: or(self.max_throttle, 0.0),
            max_brake,
            safe_stop_brake: or(self.safe_stop_brake, max_brake).min(max_brake),
            safe_stop_brake_ramp_per_tick: or(self.safe_stop_brake_ramp_per_tick, 1.0),
            safe_stop_steer_delta_per_tick: or(self.safe_stop_steer_delta_per_tick, 1.0),
        }
    }
}

/// What the supervisor sees each tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SupervisorInput {
    /// Active faults (inputs, perception, deadlines, controller, shutdown).
    pub faults: Faults,
    /// Engage request level from the driver heartbeat.
    pub engage_request: bool,
    /// Driver brake pedal override.
    pub brake_override: bool,
    /// Driver steering override.
    pub steer_override: bool,
    /// The controller's command, if it produced one this tick (its `state`
    /// is not read: the supervisor decides the state).
    pub command: Option<Actuation>,
}

/// The supervisor's decision for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorOutput {
    /// The command to transmit (always within limits), carrying the state
    /// after this tick.
    pub actuation: Actuation,
    /// True if the controller's integrators must be frozen.
    pub freeze_integrators: bool,
    /// True on the tick the vehicle became engaged (controller must reset).
    pub engaged_now: bool,
    /// True if a limit changed the controller's command this tick.
    pub limited: bool,
}

impl SupervisorOutput {
    /// State after this tick (the one the command carries).
    pub const fn state(&self) -> State {
        self.actuation.state
    }
}

/// The transmit-path supervisor; no allocation, no panics.
#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: SupervisorConfig,
    state: State,
    last: Actuation,
    last_engage_request: bool,
    /// Engage request seen low since the last engagement ended (edge detector).
    engage_armed: bool,
}

fn finite_or(v: f32, fallback: f32) -> f32 {
    if v.is_finite() {
        v
    } else {
        fallback
    }
}

impl Supervisor {
    /// Creates a supervisor in `Init`. `cfg` should have passed `validate`;
    /// an unvalidated one is logged and used [`fail_closed`](SupervisorConfig::fail_closed).
    pub fn new(cfg: SupervisorConfig) -> Self {
        if let Err(e) = cfg.validate() {
            tracing::error!(error = %e, "unvalidated supervisor limits; failing closed");
        }
        Self {
            cfg: cfg.fail_closed(),
            state: State::Init,
            last: Actuation::default(),
            last_engage_request: false,
            engage_armed: false,
        }
    }

    /// Current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Last command transmitted.
    pub fn last_actuation(&self) -> Actuation {
        self.last
    }

    /// Advances one tick: state transition, then the limited command.
    pub fn update(&mut self, input: &SupervisorInput) -> SupervisorOutput {
        let healthy = input.faults.is_empty();
        let override_active = input.brake_override || input.steer_override;
        let rising = input.engage_request && !self.last_engage_request;
        self.last_engage_request = input.engage_request;
        // A request already held while we could not engage does not count as
        // new: the driver must release and press again.
        if !input.engage_request {
            self.engage_armed = true;
        }
        let new_request = rising && self.engage_armed;

        let before = self.state;
        self.state = match self.state {
            State::Init => {
                if healthy {
                    State::Standby
                } else {
                    State::Init
                }
            }
            State::Standby => {
                if healthy && !override_active && new_request {
                    State::Engaged
                } else {
                    State::Standby
                }
            }
            State::Engaged => {
                if override_active || !input.engage_request {
                    State::Standby
                } else if !healthy || input.command.is_none() {
                    State::SafeStop
                } else {
                    State::Engaged
                }
            }
            State::SafeStop => {
                if override_active {
                    State::Standby
                } else if healthy && new_request {
                    State::Engaged
                } else if healthy && !input.engage_request {
                    State::Standby
                } else {
                    State::SafeStop
                }
            }
            // Latched: the supervisor does not enter it, and nothing leaves it.
            State::Fault => State::Fault,
        };
        let engaged_now = self.state == State::Engaged && before != State::Engaged;
        let entered_safe_stop = self.state == State::SafeStop && before != State::SafeStop;
        if engaged_now || (entered_safe_stop && input.engage_request) {
            // Any later engagement needs a fresh press.
            self.engage_armed = false;
        }

        let mut limited = false;
        let mut actuation = match self.state {
            State::Init | State::Standby => Actuation::default(),
            State::Engaged => match input.command {
                Some(cmd) => {
                    let (a, l) = self.limit(cmd);
                    limited = l;
                    a
                }
                None => self.safe_stop_step(),
            },
            State::SafeStop | State::Fault => self.safe_stop_step(),
        };
        actuation.state = self.state;
        self.last = actuation;
        SupervisorOutput {
            actuation,
            freeze_integrators: self.state != State::Engaged,
            engaged_now,
            limited,
        }
    }

    /// Applies absolute limits, the steer rate limit and brake priority.
    fn limit(&self, cmd: Actuation) -> (Actuation, bool) {
        let c = &self.cfg;
        // Fail closed on a non-finite command: zero throttle, full safe brake.
        let steer_in = finite_or(cmd.steer, self.last.steer);
        let throttle_in = finite_or(cmd.throttle, 0.0);
        let brake_in = finite_or(cmd.brake, c.safe_stop_brake);
        let mut steer = steer_in.clamp(-c.max_steer, c.max_steer);
        let d = c.max_steer_delta_per_tick;
        steer = steer.clamp(self.last.steer - d, self.last.steer + d);
        let mut throttle = throttle_in.clamp(0.0, c.max_throttle);
        let brake = brake_in.clamp(0.0, c.max_brake);
        if brake > 0.0 {
            throttle = 0.0;
        }
        let out = Actuation {
            steer,
            throttle,
            brake,
            state: cmd.state,
        };
        (out, out != cmd)
    }

    /// One tick of the safe-stop ramp from the last command.
    fn safe_stop_step(&self) -> Actuation {
        let c = &self.cfg;
        let d = c.safe_stop_steer_delta_per_tick;
        let steer = if self.last.steer > 0.0 {
            (self.last.steer - d).max(0.0)
        } else {
            (self.last.steer + d).min(0.0)
        };
        let brake = if self.last.brake >= c.safe_stop_brake {
            c.safe_stop_brake
        } else {
            (self.last.brake + c.safe_stop_brake_ramp_per_tick).min(c.safe_stop_brake)
        };
        Actuation {
            steer,
            throttle: 0.0,
            brake,
            state: self.last.state,
        }
    }
}

#[cfg(test)]
#[path = "supervisor_tests.rs"]
mod tests;
