//! `teleop-robot check-host` end to end: its output contract and its exit status. Whether the
//! host running it is fit is not asserted (it depends on the host); that the verdict, the
//! per-CPU lines and the exit status agree is.

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)] // tests fail loudly

use std::process::{Command, Output, Stdio};
use std::time::Duration;

use wait_timeout::ChildExt;

fn check_host(args: &[&str]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_teleop-robot"))
        .arg("check-host")
        .args(args)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn teleop-robot");
    match child.wait_timeout(Duration::from_secs(30)).expect("wait") {
        Some(_) => child.wait_with_output().expect("output"),
        None => {
            let _ = child.kill();
            let _ = child.wait();
            panic!("check-host did not finish in 30 s");
        }
    }
}

#[test]
fn check_host_prints_each_cpu_and_a_verdict_that_matches_its_exit_status() {
    let out = check_host(&["--seconds", "0.3"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let code = out.status.code().expect("exit code");
    assert!(
        code == 0 || code == 3,
        "exit {code}: {stdout} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cpus: Vec<&str> = stdout.lines().filter(|l| l.starts_with("cpu")).collect();
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    assert_eq!(cpus.len(), n, "one line per CPU: {stdout}");
    for l in &cpus {
        let wakeups: u64 = l
            .split_once(": ")
            .and_then(|(_, r)| r.split_whitespace().next())
            .and_then(|w| w.parse().ok())
            .unwrap_or_else(|| panic!("no wake-up count in {l}"));
        assert!(wakeups > 0, "{l}");
        assert!(l.contains("p99.9") && l.contains("max"), "{l}");
    }
    let verdict = stdout
        .lines()
        .find(|l| l.starts_with("verdict: "))
        .unwrap_or_else(|| panic!("no verdict: {stdout}"));
    if code == 0 {
        assert!(verdict.starts_with("verdict: fit"), "{verdict}");
    } else {
        assert!(verdict.starts_with("verdict: NOT FIT"), "{verdict}");
    }
}

#[test]
fn check_host_refuses_bad_durations_with_a_clear_error() {
    for bad in ["-1", "0", "nan"] {
        let out = check_host(&[&format!("--seconds={bad}")]);
        assert_eq!(out.status.code(), Some(1), "--seconds {bad}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("--seconds must be in (0, 86400]"),
            "--seconds {bad}: {err}"
        );
        assert!(out.stdout.is_empty(), "no verdict for a refused run");
    }
    let out = check_host(&["--period-ms", "0.01", "--seconds", "1"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--period-ms must be in [0.1, 1000]"));
}
