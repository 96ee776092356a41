//! Where the plant's NMEA goes: a file (for `gpsfake`, or a FIFO) or a
//! pseudo-terminal that gpsd reads like a serial receiver. Sentences are
//! written by a thread of their own, so a slow reader never stalls the
//! plant's CAN loop: a full queue drops the sentence burst (counted).

use std::io::Write;
use std::os::fd::{FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::Arc;

/// An NMEA output and its writer thread.
pub struct NmeaOut {
    tx: Option<SyncSender<String>>,
    thread: Option<std::thread::JoinHandle<()>>,
    dropped: Arc<AtomicU64>,
    /// The pseudo-terminal's master, kept open for the run.
    _pty_master: Option<Arc<std::fs::File>>,
}

fn os_err(what: &str, path: &Path) -> std::io::Error {
    let e = std::io::Error::last_os_error();
    std::io::Error::new(e.kind(), format!("{what} {}: {e}", path.display()))
}

/// Opens a pseudo-terminal in raw mode and links `link` to its slave side.
/// Returns the master (write end) and the slave's path.
fn open_pty(link: &Path) -> std::io::Result<(std::fs::File, PathBuf)> {
    // SAFETY: posix_openpt/grantpt/unlockpt/ptsname_r on a descriptor we
    // own; the name buffer is local and NUL-terminated by ptsname_r.
    unsafe {
        let fd = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY);
        if fd < 0 {
            return Err(os_err("posix_openpt for", link));
        }
        let master = OwnedFd::from_raw_fd(fd);
        if libc::grantpt(fd) != 0 || libc::unlockpt(fd) != 0 {
            return Err(os_err("grantpt/unlockpt for", link));
        }
        let mut name = [0 as libc::c_char; 128];
        if libc::ptsname_r(fd, name.as_mut_ptr(), name.len()) != 0 {
            return Err(os_err("ptsname for", link));
        }
        let slave = std::ffi::CStr::from_ptr(name.as_ptr())
            .to_string_lossy()
            .into_owned();
        // Raw mode on the line (no echo, no CR/LF translation): what gpsd
        // reads is what the plant wrote.
        let mut tio: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(fd, &mut tio) == 0 {
            libc::cfmakeraw(&mut tio);
            libc::tcsetattr(fd, libc::TCSANOW, &tio);
        }
        let _ = std::fs::remove_file(link);
        std::os::unix::fs::symlink(&slave, link)?;
        Ok((std::fs::File::from(master), PathBuf::from(slave)))
    }
}

impl NmeaOut {
    /// Writes to `path` (created or truncated; a FIFO or device is opened
    /// for writing as it is).
    pub fn file(path: &Path) -> std::io::Result<Self> {
        let f = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)
            .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
        Ok(Self::spawn(Box::new(f), None))
    }

    /// Makes a pseudo-terminal, links `link` to its slave side (the device
    /// to give gpsd) and writes to it. Returns the slave's path too.
    pub fn pty(link: &Path) -> std::io::Result<(Self, PathBuf)> {
        let (master, slave) = open_pty(link)?;
        let master = Arc::new(master);
        let writer = master.try_clone()?;
        Ok((Self::spawn(Box::new(writer), Some(master)), slave))
    }

    fn spawn(mut w: Box<dyn Write + Send>, pty: Option<Arc<std::fs::File>>) -> Self {
        let (tx, rx) = sync_channel::<String>(16);
        let thread = std::thread::Builder::new()
            .name("plant-nmea".into())
            .spawn(move || {
                for burst in rx {
                    if w.write_all(burst.as_bytes())
                        .and_then(|()| w.flush())
                        .is_err()
                    {
                        // A reader that went away: keep draining, writes are best effort.
                        continue;
                    }
                }
            })
            .ok();
        Self {
            tx: Some(tx),
            thread,
            dropped: Arc::new(AtomicU64::new(0)),
            _pty_master: pty,
        }
    }

    /// Queues one burst of sentences; a full queue drops it (counted).
    pub fn send(&self, burst: String) {
        if let Some(tx) = &self.tx {
            if let Err(TrySendError::Full(_)) = tx.try_send(burst) {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Bursts dropped because the writer was behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl Drop for NmeaOut {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
