//! The command line's behaviour at its edges (process level).

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)] // tests fail loudly

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use wait_timeout::ChildExt;

#[test]
fn a_reader_that_stops_early_is_not_an_error() {
    // 20001 CSV rows (~2 MB) to a pipe whose reader leaves after the header, as `| head -1`.
    let mut child = Command::new(env!("CARGO_BIN_EXE_teleop-robot"))
        .args(["simulate", "--csv", "-"])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn teleop-robot");
    let mut header = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut header)
        .expect("read the header");
    assert!(header.starts_with("t_s,ref_m,x_m"), "{header}");
    // The reader is dropped here: the pipe is closed.
    let status = match child.wait_timeout(Duration::from_secs(30)).expect("wait") {
        Some(s) => s,
        None => {
            let _ = child.kill();
            let _ = child.wait();
            panic!("simulate did not end after its reader left");
        }
    };
    let mut err = String::new();
    let _ = std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err);
    assert!(status.success(), "exit {status}: {err}");
    assert!(!err.contains("error"), "{err}");
}
