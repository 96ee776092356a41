//! `[route]` of the runtime configuration: where the route target comes from.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Source of the route target point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RouteSource {
    /// The vehicle sends it (`NEAT_RouteTarget` on CAN).
    #[default]
    Can,
    /// The runtime plans it from gpsd fixes along `route.file`.
    Gnss,
}

/// `[route]`: route target source, route file, gpsd and fix supervision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RouteConfig {
    /// `can` or `gnss`.
    pub source: RouteSource,
    /// Route file (GPX or GeoJSON LineString); required with `source = "gnss"`.
    pub file: Option<PathBuf>,
    /// gpsd address, `host:port`.
    pub gpsd: String,
    /// Oldest usable fix (fix time to control tick), ms.
    pub max_fix_age_ms: u64,
    /// Farthest the fix may be from the route ahead, m.
    pub max_off_route_m: f64,
}

impl Default for RouteConfig {
    fn default() -> Self {
        Self {
            source: RouteSource::Can,
            file: None,
            gpsd: "127.0.0.1:2947".into(),
            max_fix_age_ms: 1000,
            max_off_route_m: 10.0,
        }
    }
}

/// A `[route]` key with an unusable value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("route.{field} = {value}: {reason}")]
pub struct RouteConfigError {
    /// Key within `[route]`.
    pub field: &'static str,
    /// Value found.
    pub value: String,
    /// Why.
    pub reason: &'static str,
}

impl RouteConfig {
    /// Checks every key (the file itself is read by [`crate::read_route_file`]).
    pub fn validate(&self) -> Result<(), RouteConfigError> {
        let err = |field, value: String, reason| RouteConfigError {
            field,
            value,
            reason,
        };
        if self.source == RouteSource::Gnss && self.file.is_none() {
            return Err(err(
                "file",
                "(unset)".into(),
                "a route file is required with route.source = \"gnss\"",
            ));
        }
        let g = &self.gpsd;
        let port_ok = g.rsplit_once(':').is_some_and(|(host, port)| {
            !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0)
        });
        if !port_ok || g.len() > 255 || g.contains(char::is_whitespace) {
            return Err(err(
                "gpsd",
                format!("{g:?}"),
                "must be host:port (port 1-65535, no spaces)",
            ));
        }
        if !(50..=60_000).contains(&self.max_fix_age_ms) {
            return Err(err(
                "max_fix_age_ms",
                self.max_fix_age_ms.to_string(),
                "must be in 50..=60000 ms",
            ));
        }
        let m = self.max_off_route_m;
        if !(m.is_finite() && (1.0..=1000.0).contains(&m)) {
            return Err(err(
                "max_off_route_m",
                m.to_string(),
                "must be in [1, 1000] m",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_the_key() {
        RouteConfig::default().validate().unwrap();
        let mut c = RouteConfig {
            source: RouteSource::Gnss,
            ..Default::default()
        };
        assert_eq!(c.validate().unwrap_err().field, "file");
        c.file = Some("r.gpx".into());
        c.validate().unwrap();
        for bad in ["localhost", ":2947", "h:0", "h:70000", "a b:1"] {
            c.gpsd = bad.into();
            assert_eq!(c.validate().unwrap_err().field, "gpsd", "{bad}");
        }
        c.gpsd = "[::1]:2947".into();
        c.validate().unwrap();
        c.max_fix_age_ms = 10;
        assert_eq!(c.validate().unwrap_err().field, "max_fix_age_ms");
        c.max_fix_age_ms = 1000;
        c.max_off_route_m = f64::NAN;
        assert_eq!(c.validate().unwrap_err().field, "max_off_route_m");
    }
}
