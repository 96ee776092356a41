//! Numeric precision of an export and the accuracy contract that a
//! reduced-precision export is held to: measured against the fp32 export of
//! the same weights on the same frames, written into its manifest, and
//! checked before the export is committed.

use serde::{Deserialize, Serialize};

/// Numeric precision of the encoder trunks of an export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// Full f32 (the default; golden tolerance 1e-4).
    #[default]
    Fp32,
    /// Int8 weights per output channel, uint8 activations from calibration.
    Int8,
}

impl Precision {
    /// The name used on the command line and in the manifest.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Fp32 => "fp32",
            Self::Int8 => "int8",
        }
    }

    /// Whether this is the default fp32 (a manifest leaves the field out then).
    pub fn is_fp32(&self) -> bool {
        *self == Self::Fp32
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "fp32" => Ok(Self::Fp32),
            "int8" => Ok(Self::Int8),
            other => Err(format!("precision `{other}`: expected `fp32` or `int8`")),
        }
    }
}

/// Bounds a reduced-precision export must meet against fp32.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccuracyContract {
    /// Largest distance of any waypoint from its fp32 position, metres.
    pub max_waypoint_deviation_m: f64,
    /// Mean distance of the waypoints from their fp32 positions, metres.
    pub mean_waypoint_deviation_m: f64,
    /// Smallest share of frames whose red-light decision equals fp32's.
    pub min_red_light_agreement: f64,
    /// Smallest share of BEV queries (plan and light grids) whose class
    /// argmax equals fp32's.
    pub min_bev_argmax_agreement: f64,
}

/// The contract of every reduced-precision form.
pub const REDUCED_PRECISION_CONTRACT: AccuracyContract = AccuracyContract {
    max_waypoint_deviation_m: 0.10,
    mean_waypoint_deviation_m: 0.02,
    min_red_light_agreement: 0.995,
    min_bev_argmax_agreement: 0.99,
};

/// What was measured against fp32.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccuracyFigures {
    /// Frames compared.
    pub frames: usize,
    /// Largest waypoint distance from fp32, metres.
    pub max_waypoint_deviation_m: f64,
    /// Mean waypoint distance from fp32, metres.
    pub mean_waypoint_deviation_m: f64,
    /// Share of frames with fp32's red-light decision.
    pub red_light_agreement: f64,
    /// Share of BEV queries with fp32's class argmax.
    pub bev_argmax_agreement: f64,
}

impl std::fmt::Display for AccuracyFigures {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} frames: waypoints max {:.4} m, mean {:.4} m; red light agreement {:.2}%; BEV argmax agreement {:.2}%",
            self.frames,
            self.max_waypoint_deviation_m,
            self.mean_waypoint_deviation_m,
            100.0 * self.red_light_agreement,
            100.0 * self.bev_argmax_agreement
        )
    }
}

impl AccuracyContract {
    /// Every bound `figures` misses, each as a sentence with both numbers;
    /// empty when the contract is met. No frames compared is a violation.
    pub fn violations(&self, figures: &AccuracyFigures) -> Vec<String> {
        let mut v = Vec::new();
        if figures.frames == 0 {
            v.push("no evaluation frames were compared".to_string());
            return v;
        }
        // A NaN figure meets no bound.
        let at_most = |v: f64, bound: f64| v <= bound;
        let at_least = |v: f64, bound: f64| v >= bound;
        if !at_most(
            figures.max_waypoint_deviation_m,
            self.max_waypoint_deviation_m,
        ) {
            v.push(format!(
                "waypoint max deviation {:.4} m > {} m",
                figures.max_waypoint_deviation_m, self.max_waypoint_deviation_m
            ));
        }
        if !at_most(
            figures.mean_waypoint_deviation_m,
            self.mean_waypoint_deviation_m,
        ) {
            v.push(format!(
                "waypoint mean deviation {:.4} m > {} m",
                figures.mean_waypoint_deviation_m, self.mean_waypoint_deviation_m
            ));
        }
        if !at_least(figures.red_light_agreement, self.min_red_light_agreement) {
            v.push(format!(
                "red-light agreement {:.2}% < {:.2}%",
                100.0 * figures.red_light_agreement,
                100.0 * self.min_red_light_agreement
            ));
        }
        if !at_least(figures.bev_argmax_agreement, self.min_bev_argmax_agreement) {
            v.push(format!(
                "BEV argmax agreement {:.2}% < {:.2}%",
                100.0 * figures.bev_argmax_agreement,
                100.0 * self.min_bev_argmax_agreement
            ));
        }
        v
    }
}

/// One frame's outputs as the comparison reads them.
#[derive(Debug, Clone, Copy)]
pub struct FrameOutputs<'a> {
    /// Waypoints `[x, y]`, metres.
    pub waypoints_m: &'a [[f32; 2]],
    /// The red-light decision.
    pub red_light: bool,
    /// BEV occupancy logits, class major `[classes][queries]`.
    pub occupancy: &'a [f32],
    /// Number of classes.
    pub classes: usize,
}

/// Accumulates the comparison of a reduced-precision model with fp32, frame by frame.
#[derive(Debug, Clone, Default)]
pub struct AccuracyTally {
    frames: usize,
    waypoints: usize,
    max_dev_m: f64,
    sum_dev_m: f64,
    red_same: usize,
    bev_queries: usize,
    bev_same: usize,
}

/// The class with the largest logit of the query whose class-0 logit is
/// `occ[0]` (`q` queries per class).
fn argmax_per_query(occ: &[f32], classes: usize, q: usize) -> usize {
    (0..classes)
        .max_by(|&a, &b| occ[a * q].total_cmp(&occ[b * q]))
        .unwrap_or(0)
}

impl AccuracyTally {
    /// An empty tally.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one frame: `reference` from fp32, `other` from the reduced form.
    /// Outputs of different sizes are an error naming them.
    pub fn add(
        &mut self,
        reference: FrameOutputs<'_>,
        other: FrameOutputs<'_>,
    ) -> Result<(), String> {
        if reference.waypoints_m.len() != other.waypoints_m.len() {
            return Err(format!(
                "{} waypoints against fp32's {}",
                other.waypoints_m.len(),
                reference.waypoints_m.len()
            ));
        }
        if reference.classes == 0
            || reference.classes != other.classes
            || reference.occupancy.len() != other.occupancy.len()
            || !reference.occupancy.len().is_multiple_of(reference.classes)
        {
            return Err(format!(
                "BEV occupancy of {} values in {} classes against fp32's {} in {}",
                other.occupancy.len(),
                other.classes,
                reference.occupancy.len(),
                reference.classes
            ));
        }
        for (a, b) in reference.waypoints_m.iter().zip(other.waypoints_m) {
            let d = ((a[0] - b[0]) as f64).hypot((a[1] - b[1]) as f64);
            // A NaN distance poisons the maximum, so the contract refuses it.
            self.max_dev_m = if d.is_nan() {
                f64::NAN
            } else {
                self.max_dev_m.max(d)
            };
            self.sum_dev_m += d;
        }
        self.waypoints += reference.waypoints_m.len();
        self.red_same += usize::from(reference.red_light == other.red_light);
        let q = reference.occupancy.len() / reference.classes;
        for i in 0..q {
            let a = argmax_per_query(&reference.occupancy[i..], reference.classes, q);
            let b = argmax_per_query(&other.occupancy[i..], other.classes, q);
            self.bev_same += usize::from(a == b);
        }
        self.bev_queries += q;
        self.frames += 1;
        Ok(())
    }

    /// The figures so far.
    pub fn figures(&self) -> AccuracyFigures {
        let share = |n: usize, d: usize| if d == 0 { 0.0 } else { n as f64 / d as f64 };
        AccuracyFigures {
            frames: self.frames,
            max_waypoint_deviation_m: self.max_dev_m,
            mean_waypoint_deviation_m: if self.waypoints == 0 {
                0.0
            } else {
                self.sum_dev_m / self.waypoints as f64
            },
            red_light_agreement: share(self.red_same, self.frames),
            bev_argmax_agreement: share(self.bev_same, self.bev_queries),
        }
    }
}

/// How an int8 export was made and what it measured, recorded in its manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuantizationRecord {
    /// Which convolutions are int8.
    pub scope: String,
    /// How weights are quantised.
    pub weights: String,
    /// How activations are quantised.
    pub activations: String,
    /// Where the calibration frames came from.
    pub calibration_source: String,
    /// Calibration frames used.
    pub calibration_frames: usize,
    /// Where the evaluation frames came from (distinct from the calibration frames).
    pub evaluation_source: String,
    /// The contract held to.
    pub contract: AccuracyContract,
    /// The figures measured against the fp32 export of the same weights.
    pub figures: AccuracyFigures,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figures(max: f64, mean: f64, red: f64, bev: f64) -> AccuracyFigures {
        AccuracyFigures {
            frames: 10,
            max_waypoint_deviation_m: max,
            mean_waypoint_deviation_m: mean,
            red_light_agreement: red,
            bev_argmax_agreement: bev,
        }
    }

    #[test]
    fn contract_bounds_are_inclusive_and_each_miss_is_named() {
        let c = REDUCED_PRECISION_CONTRACT;
        assert!(c.violations(&figures(0.10, 0.02, 0.995, 0.99)).is_empty());
        assert!(c.violations(&figures(0.0, 0.0, 1.0, 1.0)).is_empty());
        let v = c.violations(&figures(0.11, 0.03, 0.99, 0.98));
        assert_eq!(v.len(), 4, "{v:?}");
        assert!(v[0].contains("max deviation 0.1100 m > 0.1 m"), "{v:?}");
        assert!(v[1].contains("mean deviation 0.0300 m > 0.02 m"), "{v:?}");
        assert!(
            v[2].contains("red-light agreement 99.00% < 99.50%"),
            "{v:?}"
        );
        assert!(
            v[3].contains("BEV argmax agreement 98.00% < 99.00%"),
            "{v:?}"
        );
        assert_eq!(c.violations(&figures(f64::NAN, 0.0, 1.0, 1.0)).len(), 1);
        let none = AccuracyFigures {
            frames: 0,
            ..figures(0.0, 0.0, 1.0, 1.0)
        };
        assert_eq!(c.violations(&none).len(), 1);
    }

    #[test]
    fn tally_measures_deviation_decisions_and_argmax() {
        let mut t = AccuracyTally::new();
        // Two classes, three queries, class major.
        let ref_occ = [1.0, 0.0, 5.0, 0.0, 1.0, 4.0];
        let occ = [1.0, 2.0, 3.0, 0.0, 1.0, 4.0]; // query 1 flips, query 2 flips
        let a = FrameOutputs {
            waypoints_m: &[[0.0, -1.0], [0.0, -2.0]],
            red_light: true,
            occupancy: &ref_occ,
            classes: 2,
        };
        let b = FrameOutputs {
            waypoints_m: &[[0.03, -1.04], [0.0, -2.0]],
            red_light: false,
            occupancy: &occ,
            classes: 2,
        };
        t.add(a, b).unwrap();
        t.add(a, a).unwrap();
        let f = t.figures();
        assert_eq!(f.frames, 2);
        assert!((f.max_waypoint_deviation_m - 0.05).abs() < 1e-6);
        assert!((f.mean_waypoint_deviation_m - 0.05 / 4.0).abs() < 1e-6);
        assert_eq!(f.red_light_agreement, 0.5);
        assert!((f.bev_argmax_agreement - 4.0 / 6.0).abs() < 1e-12);
        let short = FrameOutputs {
            waypoints_m: &[[0.0, 0.0]],
            ..a
        };
        assert!(t.add(a, short).is_err());
    }

    #[test]
    fn precision_names_round_trip() {
        for p in [Precision::Fp32, Precision::Int8] {
            assert_eq!(p.as_str().parse::<Precision>().unwrap(), p);
        }
        assert!("bf16".parse::<Precision>().is_err());
    }
}
