//! What the tests take from the machine: one station pair at a time, free loopback ports,
//! scratch files, and a bounded wait for a child process.

use std::fs::File;
use std::io::Read;
use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// Poll period while waiting for a process to exit (bounded by a deadline).
const EXIT_POLL: Duration = Duration::from_millis(5);

/// Serialises the tests of one process that run stations: the 1 kHz loops are timing
/// sensitive and a small machine cannot host several pairs at once. Poison-tolerant
/// (a failed test does not fail the others).
pub fn exclusive() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A free TCP port on 127.0.0.1 (bound, read, released).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(0)
}

/// A free UDP port on 127.0.0.1 (bound, read, released).
pub fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .unwrap_or(0)
}

/// A new file path in this process's scratch directory.
pub fn scratch_file(name: &str) -> Result<PathBuf, String> {
    static N: AtomicU64 = AtomicU64::new(0);
    let dir = std::env::temp_dir().join(format!("teleop-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let n = N.fetch_add(1, Ordering::Relaxed);
    Ok(dir.join(format!("{n:03}-{name}")))
}

/// The last `max` bytes of a file, lossily decoded.
pub(super) fn file_tail(path: &Path, max: usize) -> String {
    let mut buf = Vec::new();
    if File::open(path)
        .and_then(|mut f| f.read_to_end(&mut buf))
        .is_err()
    {
        return format!("(cannot read {})", path.display());
    }
    let start = buf.len().saturating_sub(max);
    String::from_utf8_lossy(&buf[start..]).into_owned()
}

/// Polls `child` until it exits or `deadline` passes.
pub(super) fn wait_deadline(child: &mut Child, deadline: Instant) -> Option<ExitStatus> {
    loop {
        match child.try_wait() {
            Ok(Some(s)) => return Some(s),
            Ok(None) => {}
            Err(_) => return None,
        }
        let now = Instant::now();
        if now >= deadline {
            return None;
        }
        std::thread::sleep(EXIT_POLL.min(deadline - now));
    }
}
