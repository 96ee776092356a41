//! Route files: a GPX route or track, or a GeoJSON LineString, read with
//! the `gpx` and `geojson` crates. The size is bounded before anything is
//! read into memory, and every point is checked.

use crate::error::RouteError;
use crate::geo::GeoPoint;
use std::io::Read;
use std::path::Path;

/// Largest route file accepted, bytes.
pub const MAX_ROUTE_FILE_BYTES: u64 = 16 << 20;
/// Most waypoints a route may have.
pub const MAX_ROUTE_POINTS: usize = 100_000;

/// Format of a route file, from its extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RouteFormat {
    /// `.gpx`: the first `<rte>`, else the segments of the first `<trk>`.
    Gpx,
    /// `.geojson` / `.json`: one LineString (bare geometry, a feature, or
    /// the only LineString feature of a collection).
    GeoJson,
}

impl RouteFormat {
    /// The format for `path`'s extension.
    pub fn of(path: &Path) -> Option<Self> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref()
        {
            Some("gpx") => Some(Self::Gpx),
            Some("geojson") | Some("json") => Some(Self::GeoJson),
            _ => None,
        }
    }
}

/// Reads the route of `path` (format from the extension).
pub fn read_route_file(path: &Path) -> Result<Vec<GeoPoint>, RouteError> {
    let format = RouteFormat::of(path).ok_or_else(|| RouteError::UnknownFormat {
        path: path.to_path_buf(),
    })?;
    let bytes = read_bounded(path)?;
    let points = match format {
        RouteFormat::Gpx => parse_gpx(path, &bytes)?,
        RouteFormat::GeoJson => parse_geojson(path, &bytes)?,
    };
    if !(2..=MAX_ROUTE_POINTS).contains(&points.len()) {
        return Err(RouteError::PointCount {
            path: path.to_path_buf(),
            count: points.len(),
            limit: MAX_ROUTE_POINTS,
        });
    }
    Ok(points)
}

fn read_bounded(path: &Path) -> Result<Vec<u8>, RouteError> {
    let io = |source| RouteError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let mut bytes = Vec::new();
    // One byte past the bound tells an over-long file (or /dev/zero) apart.
    file.take(MAX_ROUTE_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > MAX_ROUTE_FILE_BYTES {
        return Err(RouteError::TooLarge {
            path: path.to_path_buf(),
            bytes: bytes.len() as u64,
            limit: MAX_ROUTE_FILE_BYTES,
        });
    }
    Ok(bytes)
}

fn check_point(path: &Path, element: String, lat: f64, lon: f64) -> Result<GeoPoint, RouteError> {
    let p = GeoPoint {
        lat_deg: lat,
        lon_deg: lon,
    };
    if p.is_valid() {
        Ok(p)
    } else {
        Err(RouteError::BadPoint {
            path: path.to_path_buf(),
            element,
            reason: format!(
                "lat {lat}, lon {lon} is not a position (lat in [-90, 90], lon in [-180, 180])"
            ),
        })
    }
}

/// The route's points, one from each of `items` by `point` (given the
/// item's index); more than [`MAX_ROUTE_POINTS`] items are refused first.
fn route_points<T>(
    path: &Path,
    items: &[T],
    point: impl FnMut((usize, &T)) -> Result<GeoPoint, RouteError>,
) -> Result<Vec<GeoPoint>, RouteError> {
    if items.len() > MAX_ROUTE_POINTS {
        return Err(RouteError::PointCount {
            path: path.to_path_buf(),
            count: items.len(),
            limit: MAX_ROUTE_POINTS,
        });
    }
    items.iter().enumerate().map(point).collect()
}

fn parse_gpx(path: &Path, bytes: &[u8]) -> Result<Vec<GeoPoint>, RouteError> {
    let doc = gpx::read(bytes).map_err(|e| RouteError::Parse {
        path: path.to_path_buf(),
        format: "GPX",
        message: e.to_string(),
    })?;
    let (tag, points): (&str, Vec<&gpx::Waypoint>) = if let Some(r) = doc.routes.first() {
        ("rtept", r.points.iter().collect())
    } else if let Some(t) = doc.tracks.first() {
        (
            "trkpt",
            t.segments.iter().flat_map(|s| s.points.iter()).collect(),
        )
    } else {
        return Err(RouteError::NoLine {
            path: path.to_path_buf(),
            what: "GPX holds no <rte> and no <trk>".into(),
        });
    };
    route_points(path, &points, |(i, w)| {
        let p = w.point();
        check_point(path, format!("{tag} {i}"), p.y(), p.x())
    })
}

fn parse_geojson(path: &Path, bytes: &[u8]) -> Result<Vec<GeoPoint>, RouteError> {
    use geojson::{GeoJson, Value};
    let parse = |message: String| RouteError::Parse {
        path: path.to_path_buf(),
        format: "GeoJSON",
        message,
    };
    let text = std::str::from_utf8(bytes).map_err(|e| parse(e.to_string()))?;
    let doc: GeoJson = text
        .parse()
        .map_err(|e: geojson::Error| parse(e.to_string()))?;
    let no_line = |what: String| RouteError::NoLine {
        path: path.to_path_buf(),
        what,
    };
    let value = match doc {
        GeoJson::Geometry(g) => g.value,
        GeoJson::Feature(f) => {
            f.geometry
                .ok_or_else(|| no_line("the feature has no geometry".into()))?
                .value
        }
        GeoJson::FeatureCollection(c) => {
            let mut lines = c.features.into_iter().filter_map(|f| match f.geometry {
                Some(g) if matches!(g.value, Value::LineString(_)) => Some(g.value),
                _ => None,
            });
            let first = lines
                .next()
                .ok_or_else(|| no_line("the collection has no LineString feature".into()))?;
            if lines.next().is_some() {
                return Err(no_line(
                    "the collection has more than one LineString feature".into(),
                ));
            }
            first
        }
    };
    let coords = match value {
        Value::LineString(c) => c,
        other => {
            let name = match other {
                Value::Point(_) => "Point",
                Value::MultiPoint(_) => "MultiPoint",
                Value::MultiLineString(_) => "MultiLineString",
                Value::Polygon(_) => "Polygon",
                Value::MultiPolygon(_) => "MultiPolygon",
                _ => "GeometryCollection",
            };
            return Err(no_line(format!("geometry is a {name}, not a LineString")));
        }
    };
    route_points(path, &coords, |(i, c)| {
        let element = format!("coordinates[{i}]");
        if c.len() < 2 {
            return Err(RouteError::BadPoint {
                path: path.to_path_buf(),
                element,
                reason: format!("{} values, a position needs [lon, lat]", c.len()),
            });
        }
        // GeoJSON positions are [longitude, latitude(, altitude)].
        check_point(path, element, c[1], c[0])
    })
}
