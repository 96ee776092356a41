//! The installed Debian package on a real CAN interface: `deploy/test-deb.sh`
//! installs the package with `dpkg -i` into a clean Debian root, then boots
//! the vcan guest (`tests/vm/run.sh`) with that root and this test. Here the
//! unit's `ExecStart` runs inside the root, as the unit's user, against
//! `vcan0` (a config next to the installed one: scripted perception, no
//! real-time requests, which need the unit's capabilities), while
//! `neat-rt plant` drives the vehicle's side of the bus. The run must end
//! cleanly (exit 0 after `--ticks`) and its actuation frames must be on the bus.

use socketcan::{CanSocket, Frame, Socket};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `Key=` of the `[Service]` section of a unit file.
fn unit_value(unit: &str, key: &str) -> String {
    let prefix = format!("{key}=");
    unit.lines()
        .find_map(|l| l.strip_prefix(&prefix))
        .unwrap_or_else(|| panic!("neat-rt.service has no {key}="))
        .trim()
        .to_string()
}

fn run_ok(cmd: &mut Command, what: &str) {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    assert!(
        out.status.success(),
        "{what}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Unmounts the root's /proc when the test ends, passed or not.
struct ProcMount(PathBuf);

impl Drop for ProcMount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
#[ignore = "run by deploy/test-deb.sh in the vcan guest (NEAT_DEB_ROOT)"]
fn deb_exec_start_runs_on_vcan() {
    let root = PathBuf::from(
        std::env::var_os("NEAT_DEB_ROOT")
            .expect("NEAT_DEB_ROOT: the root the package is installed in"),
    );
    let iface = std::env::var("NEAT_VCAN_IFACE").unwrap_or_else(|_| "vcan0".to_string());
    let unit_path = root.join("usr/lib/systemd/system/neat-rt.service");
    let unit = std::fs::read_to_string(&unit_path)
        .unwrap_or_else(|e| panic!("{}: {e}", unit_path.display()));
    let exec_start = unit_value(&unit, "ExecStart");
    let user = unit_value(&unit, "User");
    let workdir = unit_value(&unit, "WorkingDirectory");
    let installed = "/etc/neat-rt/neat.toml";
    assert!(
        exec_start.contains(installed),
        "ExecStart does not read {installed}: {exec_start}"
    );

    // The installed config with the bus interface of this guest, scripted
    // perception and the real-time requests off.
    let conf = std::fs::read_to_string(root.join(&installed[1..])).expect("installed neat.toml");
    assert!(conf.contains("[can]"), "installed neat.toml has no [can]");
    let vcan_conf = "/etc/neat-rt/vcan.toml";
    std::fs::write(
        root.join(&vcan_conf[1..]),
        format!(
            "[can]\ntransport = \"socketcan\"\ninterface = \"{iface}\"\n\n\
             [perception]\nmode = \"scripted\"\n\n\
             [realtime]\ncpu_latency_request = false\n\n\
             [realtime.control]\nfifo_priority = 0\nmlockall = false\n\n\
             [realtime.perception]\nfifo_priority = 0\nmlockall = false\n"
        ),
    )
    .expect("write vcan.toml");
    let proc_dir = root.join("proc");
    run_ok(
        Command::new("mount")
            .args(["-t", "proc", "proc"])
            .arg(&proc_dir),
        "mount /proc in the root",
    );
    let _proc = ProcMount(proc_dir);
    // StateDirectory= makes the working directory under systemd.
    run_ok(
        Command::new("chroot").arg(&root).args([
            "/usr/bin/install",
            "-d",
            "-o",
            &user,
            "-g",
            &user,
            &workdir,
        ]),
        "create the working directory",
    );

    let rx = CanSocket::open(&iface).unwrap_or_else(|e| panic!("open {iface}: {e}"));
    rx.set_read_timeout(Duration::from_millis(100)).unwrap();
    let plant = Command::new(env!("CARGO_BIN_EXE_neat-rt"))
        .args(["plant", "--iface", &iface, "--engage", "--duration-s", "60"])
        .args(["--report-s", "0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start neat-rt plant");
    let mut plant = KillOnDrop(plant);

    // The unit's command line, with the vcan config, as the unit's user in
    // the root (coreutils' chroot of the root switches the user).
    let command = format!(
        "cd '{workdir}' && exec {} --ticks 60",
        exec_start.replace(installed, vcan_conf)
    );
    let service = Command::new("chroot")
        .arg(&root)
        .args([
            "/usr/sbin/chroot",
            &format!("--userspec={user}:{user}"),
            "/",
        ])
        .args(["/bin/sh", "-c", &command])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start ExecStart in the root");
    let pid = service.id();
    let reader = std::thread::spawn(move || service.wait_with_output());
    let t0 = Instant::now();
    let mut actuation = 0u32;
    while !reader.is_finished() && t0.elapsed() < Duration::from_secs(120) {
        if let Ok(f) = rx.read_frame() {
            if f.raw_id() == 0x120 {
                actuation += 1;
            }
        }
    }
    if !reader.is_finished() {
        let _ = Command::new("kill").arg(pid.to_string()).status();
    }
    let out = reader.join().unwrap().expect("wait for ExecStart");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let _ = plant.0.kill();
    assert_eq!(
        out.status.code(),
        Some(0),
        "ExecStart in the root: {}\n{stdout}\n{stderr}",
        out.status
    );
    assert!(
        stdout.lines().any(|l| l.starts_with("ticks")),
        "no run summary:\n{stdout}\n{stderr}"
    );
    // 60 ticks of 50 ms: one actuation frame each (safe-stop frames at the end too).
    assert!(
        actuation >= 50,
        "{actuation} NEAT_Actuation frames on {iface} from the installed service\n{stdout}\n{stderr}"
    );
}

/// Kills the vehicle process when the test ends.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
