//! A scripted traffic light: a stop line on the route and a timed schedule.

use crate::error::PlantError;

/// What the light shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LightPhase {
    /// Stop before the line.
    Red,
    /// Go.
    Green,
}

/// A sequence of timed phases, from plant time 0. After the last phase the
/// schedule repeats when `repeat`, else stays in the last phase.
#[derive(Debug, Clone, PartialEq)]
pub struct LightSchedule {
    phases: Vec<(LightPhase, f64)>,
    repeat: bool,
    cycle_s: f64,
}

impl LightSchedule {
    /// Builds a schedule of `(phase, duration_s)` pairs (durations > 0).
    pub fn new(phases: Vec<(LightPhase, f64)>, repeat: bool) -> Result<Self, PlantError> {
        if phases.is_empty() {
            return Err(PlantError::Light("schedule has no phase".into()));
        }
        for (i, (_, d)) in phases.iter().enumerate() {
            if !(d.is_finite() && *d > 0.0) {
                return Err(PlantError::Light(format!(
                    "phase {i} duration {d} s must be finite and > 0"
                )));
            }
        }
        let cycle_s = phases.iter().map(|p| p.1).sum();
        Ok(Self {
            phases,
            repeat,
            cycle_s,
        })
    }

    /// Red for `red_s` from time 0, then green for ever.
    pub fn red_then_green(red_s: f64) -> Result<Self, PlantError> {
        Self::new(
            vec![(LightPhase::Red, red_s), (LightPhase::Green, f64::MAX)],
            false,
        )
    }

    /// The phase at plant time `t_s` (times before 0 count as 0).
    pub fn phase_at(&self, t_s: f64) -> LightPhase {
        let mut t = t_s.max(0.0);
        if self.repeat {
            t %= self.cycle_s;
        }
        for &(phase, d) in &self.phases {
            if t < d {
                return phase;
            }
            t -= d;
        }
        self.phases[self.phases.len() - 1].0
    }
}

/// A traffic light whose stop line lies on the route.
#[derive(Debug, Clone, PartialEq)]
pub struct TrafficLight {
    /// Arc length of the stop line along the route, metres.
    pub stop_line_s_m: f64,
    /// When it is red.
    pub schedule: LightSchedule,
}

impl TrafficLight {
    /// Parses `<stop line m>@<phase>:<s>,<phase>:<s>...[,repeat]`, e.g.
    /// `60@red:12,green:1000`.
    pub fn parse_spec(spec: &str) -> Result<Self, PlantError> {
        let (s, rest) = spec.split_once('@').ok_or_else(|| {
            PlantError::Light(format!("`{spec}`: expected <stop line m>@<phases>"))
        })?;
        let stop_line_s_m: f64 = s
            .trim()
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| PlantError::Light(format!("stop line `{s}` is not a distance >= 0")))?;
        let mut phases = Vec::new();
        let mut repeat = false;
        for part in rest.split(',').map(str::trim) {
            if part == "repeat" {
                repeat = true;
                continue;
            }
            let (name, d) = part.split_once(':').ok_or_else(|| {
                PlantError::Light(format!("phase `{part}`: expected red:<s> or green:<s>"))
            })?;
            let phase = match name {
                "red" => LightPhase::Red,
                "green" => LightPhase::Green,
                _ => {
                    return Err(PlantError::Light(format!(
                        "phase `{part}`: unknown colour `{name}`"
                    )))
                }
            };
            let d: f64 = d.parse().map_err(|_| {
                PlantError::Light(format!("phase `{part}`: duration is not a number"))
            })?;
            phases.push((phase, d));
        }
        Ok(Self {
            stop_line_s_m,
            schedule: LightSchedule::new(phases, repeat)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_phases() {
        let l = TrafficLight::parse_spec("60@red:10,green:5,repeat").unwrap();
        assert_eq!(l.stop_line_s_m, 60.0);
        assert_eq!(l.schedule.phase_at(0.0), LightPhase::Red);
        assert_eq!(l.schedule.phase_at(9.99), LightPhase::Red);
        assert_eq!(l.schedule.phase_at(10.0), LightPhase::Green);
        assert_eq!(l.schedule.phase_at(15.5), LightPhase::Red);
        let once = LightSchedule::new(
            vec![(LightPhase::Green, 1.0), (LightPhase::Red, 1.0)],
            false,
        )
        .unwrap();
        assert_eq!(once.phase_at(100.0), LightPhase::Red);
        let rg = LightSchedule::red_then_green(3.0).unwrap();
        assert_eq!(rg.phase_at(2.0), LightPhase::Red);
        assert_eq!(rg.phase_at(1e9), LightPhase::Green);
    }

    #[test]
    fn bad_specs_are_named() {
        for (spec, needle) in [
            ("red:3", "stop line"),
            ("x@red:3", "`x`"),
            ("10@amber:3", "amber"),
            ("10@red:0", "duration 0"),
            ("10@red:z", "`red:z`"),
        ] {
            let e = TrafficLight::parse_spec(spec).unwrap_err().to_string();
            assert!(e.contains(needle), "{spec}: {e}");
        }
    }
}
