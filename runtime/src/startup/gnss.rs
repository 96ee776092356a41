//! The GNSS route planning of `[route]`: the route file read and checked,
//! the official planner over it.

use super::StartupError;
use crate::config::RuntimeConfig;
use crate::gnss::{GnssLimits, GnssOptions};

/// The GNSS options of `cfg` (`None` with `route.source = "can"`).
pub fn gnss_from_config(cfg: &RuntimeConfig) -> Result<Option<GnssOptions>, StartupError> {
    let r = &cfg.route;
    let Some(path) = r
        .file
        .as_ref()
        .filter(|_| r.source == neat_route::RouteSource::Gnss)
    else {
        return Ok(None);
    };
    let route = neat_route::read_route_file(path).map_err(StartupError::RouteFile)?;
    let planner = neat_route::RoutePlanner::official(&route).map_err(|source| {
        StartupError::RoutePlanner {
            path: path.clone(),
            source,
        }
    })?;
    Ok(Some(GnssOptions {
        gpsd: r.gpsd.clone(),
        planner,
        limits: GnssLimits {
            max_fix_age_ns: r.max_fix_age_ms.saturating_mul(1_000_000),
            max_off_route_m: r.max_off_route_m as f32,
        },
    }))
}
