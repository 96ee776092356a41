//! Reports of gpsd's JSON protocol (one JSON object a line, `class` names
//! the report): TPV (time, position, velocity) and ATT (attitude). Parsing
//! only; the connection lives with the runtime's GNSS task. A TPV, ATT or
//! SKY report is parsed without allocating (its strings are borrowed from
//! the line).

use serde::Deserialize;
use std::borrow::Cow;
use std::time::SystemTime;

/// The request that makes gpsd stream JSON reports.
pub const WATCH_REQUEST: &[u8] = b"?WATCH={\"enable\":true,\"json\":true};\n";

/// Longest report line accepted, bytes (gpsd's own reports stay well
/// below; SKY with many satellites is the largest).
pub const MAX_GPSD_LINE_BYTES: usize = 16 * 1024;

/// A TPV report's fields that route planning uses.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Tpv {
    /// NMEA mode: 0 unknown, 1 no fix, 2 2D, 3 3D.
    pub mode: u8,
    /// Time of the fix (UTC), when gpsd has one.
    pub time: Option<SystemTime>,
    /// Latitude, degrees.
    pub lat_deg: Option<f64>,
    /// Longitude, degrees.
    pub lon_deg: Option<f64>,
    /// Course over ground, degrees clockwise from true north.
    pub track_deg: Option<f64>,
    /// Speed over ground, m/s.
    pub speed_mps: Option<f64>,
}

/// An ATT report's heading.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Att {
    /// Heading, degrees clockwise from true north.
    pub heading_deg: Option<f64>,
}

/// One gpsd report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Report {
    /// Time-position-velocity.
    Tpv(Tpv),
    /// Attitude.
    Att(Att),
    /// Any other class (VERSION, DEVICES, WATCH, SKY, ...).
    Other,
}

/// Why a line is not a usable report.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpsdError {
    /// Not a JSON object with a `class`.
    #[error("gpsd report is not valid JSON: {0}")]
    Json(String),
    /// A TPV with a `time` that is not RFC 3339.
    #[error("gpsd TPV time {0:?} is not RFC 3339")]
    Time(String),
}

#[derive(Deserialize)]
struct Raw<'a> {
    #[serde(borrow)]
    class: Cow<'a, str>,
    #[serde(default)]
    mode: Option<u8>,
    // RFC 3339 has nothing to escape: borrowed (an escaped time is a JSON error).
    #[serde(default, borrow)]
    time: Option<&'a str>,
    #[serde(default)]
    lat: Option<f64>,
    #[serde(default)]
    lon: Option<f64>,
    #[serde(default)]
    track: Option<f64>,
    #[serde(default)]
    speed: Option<f64>,
    #[serde(default)]
    heading: Option<f64>,
    /// SKY's satellite list, skipped element by element.
    #[serde(default)]
    #[allow(dead_code)]
    satellites: Option<SkipSeq>,
}

/// A JSON array read and dropped one element at a time. serde_json skips an
/// unknown value with a nesting stack that allocates from the second level
/// on (an array of objects); this keeps each skipped element at one level.
struct SkipSeq;

impl<'de> Deserialize<'de> for SkipSeq {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = SkipSeq;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an array")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<SkipSeq, A::Error> {
                while seq.next_element::<serde::de::IgnoredAny>()?.is_some() {}
                Ok(SkipSeq)
            }
        }
        d.deserialize_seq(V)
    }
}

/// Parses one report line. Non-finite numbers are dropped (as absent).
pub fn parse_report(line: &str) -> Result<Report, GpsdError> {
    let raw: Raw = serde_json::from_str(line).map_err(|e| GpsdError::Json(e.to_string()))?;
    let finite = |v: Option<f64>| v.filter(|x| x.is_finite());
    Ok(match raw.class.as_ref() {
        "TPV" => {
            let time = match raw.time {
                Some(t) => {
                    Some(humantime::parse_rfc3339_weak(t).map_err(|_| GpsdError::Time(t.into()))?)
                }
                None => None,
            };
            Report::Tpv(Tpv {
                mode: raw.mode.unwrap_or(0),
                time,
                lat_deg: finite(raw.lat),
                lon_deg: finite(raw.lon),
                track_deg: finite(raw.track),
                speed_mps: finite(raw.speed),
            })
        }
        "ATT" => Report::Att(Att {
            heading_deg: finite(raw.heading),
        }),
        _ => Report::Other,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tpv_att_and_others() {
        let l = r#"{"class":"TPV","device":"/dev/pts/1","mode":3,"time":"2026-12-18T03:47:00.250Z","lat":48.1,"lon":11.5,"alt":500.0,"track":90.5,"speed":4.2}"#;
        let Report::Tpv(t) = parse_report(l).unwrap() else {
            panic!("not a TPV")
        };
        assert_eq!((t.mode, t.lat_deg, t.lon_deg), (3, Some(48.1), Some(11.5)));
        assert_eq!((t.track_deg, t.speed_mps), (Some(90.5), Some(4.2)));
        let since = t
            .time
            .unwrap()
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap();
        assert_eq!(since.subsec_millis(), 250);
        let a = parse_report(r#"{"class":"ATT","heading":271.0}"#).unwrap();
        assert_eq!(
            a,
            Report::Att(Att {
                heading_deg: Some(271.0)
            })
        );
        let v = parse_report(r#"{"class":"VERSION","release":"3.25"}"#).unwrap();
        assert_eq!(v, Report::Other);
        // No fix: mode 1, no position.
        let Report::Tpv(t) = parse_report(r#"{"class":"TPV","mode":1}"#).unwrap() else {
            panic!()
        };
        assert_eq!((t.mode, t.lat_deg, t.time), (1, None, None));
    }

    #[test]
    fn bad_lines_are_errors() {
        for l in [
            "",
            "{",
            "[1,2]",
            r#"{"mode":3}"#,
            r#"{"class":"TPV","lat":"x"}"#,
            "\u{0}\u{1}",
        ] {
            assert!(matches!(parse_report(l), Err(GpsdError::Json(_))), "{l:?}");
        }
        let e = parse_report(r#"{"class":"TPV","mode":3,"time":"yesterday"}"#);
        assert!(matches!(e, Err(GpsdError::Time(_))));
    }
}
