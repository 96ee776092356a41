//! Route files: GPX routes and tracks, GeoJSON LineStrings, and the errors
//! that name the file and the element.

use neat_route::{read_route_file, RouteError, MAX_ROUTE_FILE_BYTES};
use std::path::PathBuf;

fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> PathBuf {
    let p = dir.path().join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const GPX_HEAD: &str = r#"<?xml version="1.0"?><gpx version="1.1" creator="t" xmlns="http://www.topografix.com/GPX/1/1">"#;

#[test]
fn gpx_track_and_route() {
    let d = tempfile::tempdir().unwrap();
    let trk = write(
        &d,
        "t.gpx",
        &format!(
            "{GPX_HEAD}<trk><trkseg><trkpt lat=\"48.1\" lon=\"11.5\"/><trkpt lat=\"48.2\" lon=\"11.6\"/></trkseg>\
             <trkseg><trkpt lat=\"48.3\" lon=\"11.7\"/></trkseg></trk></gpx>"
        ),
    );
    let pts = read_route_file(&trk).unwrap();
    assert_eq!(pts.len(), 3);
    assert_eq!((pts[2].lat_deg, pts[2].lon_deg), (48.3, 11.7));
    let rte = write(
        &d,
        "r.gpx",
        &format!(
            "{GPX_HEAD}<rte><rtept lat=\"1\" lon=\"2\"/><rtept lat=\"3\" lon=\"4\"/></rte></gpx>"
        ),
    );
    let pts = read_route_file(&rte).unwrap();
    assert_eq!((pts[1].lat_deg, pts[1].lon_deg), (3.0, 4.0));
}

#[test]
fn geojson_line_in_every_wrapping() {
    let d = tempfile::tempdir().unwrap();
    let geom = r#"{"type":"LineString","coordinates":[[11.5,48.1],[11.6,48.2,500.0]]}"#;
    let feature = format!(r#"{{"type":"Feature","properties":{{}},"geometry":{geom}}}"#);
    let point =
        r#"{"type":"Feature","properties":{},"geometry":{"type":"Point","coordinates":[0,0]}}"#;
    let coll = format!(r#"{{"type":"FeatureCollection","features":[{point},{feature}]}}"#);
    for (name, text) in [
        ("g.geojson", geom.to_string()),
        ("f.json", feature),
        ("c.geojson", coll),
    ] {
        let pts = read_route_file(&write(&d, name, &text)).unwrap();
        // [lon, lat] in the file.
        assert_eq!((pts[0].lat_deg, pts[0].lon_deg), (48.1, 11.5), "{name}");
        assert_eq!(pts.len(), 2);
    }
}

#[test]
fn bad_files_name_the_file_and_element() {
    let d = tempfile::tempdir().unwrap();
    let cases: [(&str, String, &str); 8] = [
        ("a.txt", "x".into(), "unknown format"),
        ("b.gpx", "not xml at all".into(), "not valid GPX"),
        (
            "c.gpx",
            format!("{GPX_HEAD}</gpx>"),
            "no <rte> and no <trk>",
        ),
        (
            "d.gpx",
            format!("{GPX_HEAD}<rte><rtept lat=\"1\" lon=\"2\"/></rte></gpx>"),
            "1 points",
        ),
        ("e.geojson", "{\"type\":".into(), "not valid GeoJSON"),
        (
            "f.geojson",
            r#"{"type":"LineString","coordinates":[[0,0],[200,95]]}"#.into(),
            "coordinates[1]",
        ),
        (
            "g.geojson",
            r#"{"type":"Point","coordinates":[0,0]}"#.into(),
            "not a LineString",
        ),
        (
            "h.geojson",
            r#"{"type":"LineString","coordinates":[[0,0],[1e308,1]]}"#.into(),
            "coordinates[1]",
        ),
    ];
    for (name, text, want) in cases {
        let p = write(&d, name, &text);
        let e = read_route_file(&p).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(want), "{name}: {e}");
    }
    let missing = d.path().join("missing.gpx");
    assert!(matches!(
        read_route_file(&missing),
        Err(RouteError::Io { .. })
    ));
}

#[test]
fn oversized_file_is_refused_by_its_size() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("big.geojson");
    let f = std::fs::File::create(&p).unwrap();
    f.set_len(MAX_ROUTE_FILE_BYTES + 10).unwrap();
    let e = read_route_file(&p).unwrap_err();
    assert!(matches!(e, RouteError::TooLarge { .. }), "{e}");
    assert!(e.to_string().contains("MAX_ROUTE_FILE_BYTES"));
}
