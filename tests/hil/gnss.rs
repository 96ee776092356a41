//! The GNSS side of a bench: route file, NMEA pseudo-terminal, gpsd.

use super::*;

// ------------------------------------------------------------------ gnss

/// The GNSS side of a bench: the plant's route as a route file, a
/// pseudo-terminal carrying the vehicle's NMEA, and gpsd reading it.
pub struct GnssBench {
    pub gpsd: Child,
    pub port: u16,
    pub nmea: neat_plant::nmea_out::NmeaOut,
    pub planner: neat_route::RoutePlanner,
}

/// NMEA fixes per second of the feed.
pub const GNSS_FIX_PERIOD: Duration = Duration::from_millis(100);

impl GnssBench {
    pub fn start(dir: &Path, route: &Route) -> Self {
        let route_file = dir.join("route.geojson");
        // The route as the official agent gets it (points up to 50 m apart).
        let spacing_m = neat_plant::nmea::OFFICIAL_ROUTE_SPACING_M;
        std::fs::write(
            &route_file,
            neat_plant::nmea::route_geojson(route, spacing_m),
        )
        .expect("write route file");
        let points = neat_route::read_route_file(&route_file).expect("read route file");
        let planner = neat_route::RoutePlanner::official(&points).expect("planner");
        let (nmea, device) =
            neat_plant::nmea_out::NmeaOut::pty(&dir.join("gps0")).expect("NMEA pseudo-terminal");
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("free port")
            .port();
        let gpsd_bin = ["gpsd", "/usr/sbin/gpsd"]
            .into_iter()
            .find(|b| Command::new(b).arg("-V").output().is_ok())
            .expect("gpsd (Debian package gpsd) on PATH or in /usr/sbin");
        // -N foreground, -n read the device without a client, -b read-only
        // (no probing writes), -S port, -F its control socket.
        let gpsd = Command::new(gpsd_bin)
            .args(["-N", "-n", "-b", "-S", &port.to_string(), "-F"])
            .arg(dir.join("gpsd.sock"))
            .arg(&device)
            .stdout(Stdio::null())
            .stderr(Stdio::from(
                std::fs::File::create(dir.join("gpsd.err")).expect("gpsd.err"),
            ))
            .spawn()
            .expect("start gpsd");
        let t0 = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "gpsd does not listen on {port}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        report(&format!(
            "gnss bench: gpsd on port {port} reading {} ({} route points every {spacing_m} m)",
            device.display(),
            points.len()
        ));
        Self {
            gpsd,
            port,
            nmea,
            planner,
        }
    }

    pub fn options(&self) -> realtime::GnssOptions {
        let r = neat_route::RouteConfig::default();
        realtime::GnssOptions {
            gpsd: format!("127.0.0.1:{}", self.port),
            planner: self.planner.clone(),
            limits: neat_runtime::gnss::GnssLimits {
                max_fix_age_ns: r.max_fix_age_ms * 1_000_000,
                max_off_route_m: r.max_off_route_m as f32,
            },
        }
    }

    /// Writes the vehicle's pose every [`GNSS_FIX_PERIOD`] until the run
    /// ends or the script stops the feed. Fix times are whole centiseconds
    /// (NMEA's resolution), so the recorded time is the one gpsd reports.
    pub fn feed(&self, ctl: &Ctl) {
        while !ctl.done.load(Ordering::SeqCst) {
            if !ctl.gnss_stop.load(Ordering::SeqCst) {
                if let Some(state) = ctl.snap().state {
                    let utc_us = realtime_us() / 10_000 * 10_000;
                    let utc = std::time::UNIX_EPOCH + Duration::from_micros(utc_us);
                    let mut burst = String::new();
                    neat_plant::nmea::write_fix(&mut burst, &state, utc);
                    self.nmea.send(burst);
                    ctl.gnss_last_fix_us.store(utc_us, Ordering::SeqCst);
                }
            }
            std::thread::sleep(GNSS_FIX_PERIOD);
        }
    }
}

impl Drop for GnssBench {
    fn drop(&mut self) {
        let _ = self.gpsd.kill();
        let _ = self.gpsd.wait();
    }
}
