//! Harness for the end-to-end tests: builds `teleop-robot` and `teleop-operator` once
//! per test process, starts them as child processes on loopback with explicit ports,
//! reads their JSON-lines stdout on a thread per child and waits on events with a
//! deadline. Children are killed and reaped on drop (also when a test panics), so no
//! test leaves orphans behind.
//!
//! Nothing here sleeps to synchronise: every wait is on an event (a stdout line or a
//! process exit) and bounded by a timeout.
//!
//! This file holds [`Station`], one type whose methods (waits, signals, exit, context for a
//! failure) share its reader thread and line buffer. What every station needs is beside it:
//! the build (`build.rs`), the waits' bounds (`bounds.rs`), the machine's ports, scratch
//! files and lock (`host.rs`), and the typed look-ups of the lines (`events.rs`).

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde_json::Value;
pub use teleop_common::msg::{LinkState, SafetyReason, SafetyState};
pub use teleop_common::schema::{OperatorEvent, RobotEvent, ShutdownFigures, StopFigures};

mod bounds;
mod build;
mod events;
mod host;

pub use bounds::{ARM_TIMEOUT, ExitBounds, TERM_GRACE, exit_bounds};
pub use build::{BUILD_TIMEOUT, Bins, bins, is_per_crate_cargo_var};
pub use events::*;
pub use host::{exclusive, free_port, free_udp_port, scratch_file};
use host::{file_tail, wait_deadline};

/// How many stdout lines an error message quotes.
const TAIL_LINES: usize = 20;
/// How many bytes of a child's stderr an error message quotes.
const STDERR_TAIL_BYTES: usize = 2000;

/// Starts a robot listening on `tcp/127.0.0.1:{port}` with `robot_args` and, once its link
/// monitor runs, an operator connected to it with `operator_args`; returns both once the
/// robot is armed. Labels are `{name}-robot` and `{name}-operator`.
pub fn armed_pair(
    name: &str,
    port: u16,
    robot_args: &[&str],
    operator_args: &[&str],
) -> Result<(Station, Station), String> {
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let robot = Station::robot(&format!("{name}-robot"), name, &endpoint, robot_args)?;
    robot.wait_for(ARM_TIMEOUT, is_any_link)?;
    let op = Station::operator(&format!("{name}-operator"), name, &endpoint, operator_args)?;
    robot.wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))?;
    Ok((robot, op))
}

/// Why a wait ended without the awaited line.
#[derive(Debug)]
enum WaitFail {
    /// The deadline passed.
    Timeout,
    /// The child's stdout closed (it exited).
    Closed,
}

/// Which binary a [`Station`] runs (for its exit bound).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `teleop-robot`.
    Robot,
    /// `teleop-operator`.
    Operator,
    /// Anything else (no bound of its own: the grace only).
    Other,
}

/// One running binary: its process, its stdout lines as JSON, its stderr in a file.
#[derive(Debug)]
pub struct Station {
    label: String,
    kind: Kind,
    child: Option<Child>,
    status: Option<ExitStatus>,
    /// Lines not yet consumed by a wait, in order.
    pub lines: Receiver<Value>,
    /// Every line seen so far (consumed or not).
    pub all: Arc<Mutex<Vec<Value>>>,
    stderr_path: PathBuf,
    /// When the process was started.
    pub started: Instant,
}

impl Station {
    /// Starts `program args` in `cwd` with `RUST_LOG=warn`, stdout piped to a reader
    /// thread, stderr to a scratch file.
    pub fn spawn(label: &str, program: &Path, cwd: &Path, args: &[String]) -> Result<Self, String> {
        let stderr_path = scratch_file(&format!("{label}.stderr"))?;
        let stderr = File::create(&stderr_path)
            .map_err(|e| format!("creating {}: {e}", stderr_path.display()))?;
        let mut child = Command::new(program)
            .current_dir(cwd)
            .args(args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .map_err(|e| format!("starting {label} ({}): {e}", program.display()))?;
        let started = Instant::now();
        let Some(stdout) = child.stdout.take() else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("{label}: no stdout pipe"));
        };
        let (tx, lines) = mpsc::channel();
        let all = Arc::new(Mutex::new(Vec::new()));
        let all_w = Arc::clone(&all);
        let spawned = std::thread::Builder::new()
            .name(format!("{label}-stdout"))
            .spawn(move || {
                for line in BufReader::new(stdout).lines() {
                    let Ok(line) = line else { break };
                    let v = serde_json::from_str::<Value>(&line)
                        .unwrap_or_else(|_| serde_json::json!({"event": "non-json", "raw": line}));
                    all_w
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .push(v.clone());
                    // When nobody listens any more, keep draining so the pipe never fills.
                    let _ = tx.send(v);
                }
            });
        if let Err(e) = spawned {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("{label}: reader thread: {e}"));
        }
        eprintln!(
            "harness: started {label} (pid {}): {}",
            child.id(),
            args.join(" ")
        );
        Ok(Self {
            label: label.to_owned(),
            kind: Kind::Other,
            child: Some(child),
            status: None,
            lines,
            all,
            stderr_path,
            started,
        })
    }

    /// Starts `teleop-robot run` listening on `listen` (e.g. `tcp/127.0.0.1:7447`) with
    /// the loopback Zenoh file and rig `rig`, plus `extra` arguments.
    pub fn robot(label: &str, rig: &str, listen: &str, extra: &[&str]) -> Result<Self, String> {
        let b = bins()?;
        let mut args: Vec<String> = [
            "run",
            "--zenoh",
            "deploy/zenoh/loopback-robot.json5",
            "--listen",
            listen,
            "--rig-name",
            rig,
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        let mut st = Self::spawn(label, &b.robot, &b.root, &args)?;
        st.kind = Kind::Robot;
        Ok(st)
    }

    /// Starts `teleop-operator run` connecting to `connect` with the loopback Zenoh file
    /// and rig `rig`, headless, with the simulated PHANTOM, plus `extra` arguments (`--intent`,
    /// `--deadman`, ...).
    pub fn operator(label: &str, rig: &str, connect: &str, extra: &[&str]) -> Result<Self, String> {
        let b = bins()?;
        let mut args: Vec<String> = [
            "run",
            "--zenoh",
            "deploy/zenoh/loopback-operator.json5",
            "--connect",
            connect,
            "--rig-name",
            rig,
            "--headless",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        let mut st = Self::spawn(label, &b.operator, &b.root, &args)?;
        st.kind = Kind::Operator;
        Ok(st)
    }

    /// How long after a stop request this station may take to exit by its own bound.
    pub fn exit_bound(&self) -> Duration {
        let b = exit_bounds().unwrap_or(ExitBounds {
            robot_stop: Duration::ZERO,
            robot_exit: Duration::ZERO,
            operator_exit: Duration::ZERO,
        });
        match self.kind {
            Kind::Robot => b.robot_total(),
            Kind::Operator => b.operator_exit,
            Kind::Other => Duration::ZERO,
        }
    }

    /// Sends `sig`; returns when it was sent.
    pub fn signal(&self, sig: Signal) -> Result<Instant, String> {
        let Some(child) = self.child.as_ref() else {
            return Err(format!("{}: no process", self.label));
        };
        let pid = Pid::from_raw(i32::try_from(child.id()).unwrap_or(i32::MAX));
        let t = Instant::now();
        kill(pid, sig).map_err(|e| format!("{sig} to {}: {e}", self.label))?;
        Ok(t)
    }

    /// The label given at start.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// Process id (0 once reaped).
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    fn wait_inner(
        &self,
        timeout: Duration,
        pred: &mut dyn FnMut(&Value) -> bool,
    ) -> Result<Value, WaitFail> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(v) if pred(&v) => return Ok(v),
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => return Err(WaitFail::Timeout),
                Err(RecvTimeoutError::Disconnected) => return Err(WaitFail::Closed),
            }
        }
    }

    /// Waits up to `timeout` for the next line matching `pred` (lines before it are
    /// consumed). On failure the error quotes the last lines and the stderr tail.
    pub fn wait_for(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&Value) -> bool,
    ) -> Result<Value, String> {
        self.wait_inner(timeout, &mut pred).map_err(|f| {
            let why = match f {
                WaitFail::Timeout => format!("timed out after {timeout:?}"),
                WaitFail::Closed => "stdout closed (process exited)".to_owned(),
            };
            format!("{}: {why}\n{}", self.label, self.context())
        })
    }

    /// Waits for the next line that `parse` accepts and returns what it made of it.
    pub fn wait_typed<T>(
        &self,
        timeout: Duration,
        mut parse: impl FnMut(&Value) -> Option<T>,
    ) -> Result<T, String> {
        let mut found = None;
        self.wait_for(timeout, |v| {
            found = parse(v);
            found.is_some()
        })?;
        found.ok_or_else(|| format!("{}: the awaited line vanished", self.label))
    }

    /// The last line `parse` accepts among every line seen so far.
    pub fn last_typed<T>(&self, parse: impl FnMut(&Value) -> Option<T>) -> Option<T> {
        self.all_lines().iter().rev().find_map(parse)
    }

    /// Checks that no line matching `pred` arrives for `window` (a timeout is success).
    /// Fails if such a line arrives or if the process exits meanwhile.
    pub fn expect_none(
        &self,
        window: Duration,
        what: &str,
        mut pred: impl FnMut(&Value) -> bool,
    ) -> Result<(), String> {
        match self.wait_inner(window, &mut pred) {
            Err(WaitFail::Timeout) => Ok(()),
            Ok(v) => Err(format!(
                "{}: unexpected {what} within {window:?}: {v}\n{}",
                self.label,
                self.context()
            )),
            Err(WaitFail::Closed) => Err(format!(
                "{}: exited while checking for no {what}\n{}",
                self.label,
                self.context()
            )),
        }
    }

    /// Snapshot of every line seen so far.
    pub fn all_lines(&self) -> Vec<Value> {
        self.all
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// Everything the process wrote to stderr so far (lossy UTF-8; empty if unreadable).
    pub fn stderr_text(&self) -> String {
        std::fs::read(&self.stderr_path)
            .map(|b| String::from_utf8_lossy(&b).into_owned())
            .unwrap_or_default()
    }

    /// The last stdout lines and the stderr tail, for error messages.
    pub fn context(&self) -> String {
        let all = self.all_lines();
        let mut tail: VecDeque<&Value> = VecDeque::new();
        for v in &all {
            if tail.len() == TAIL_LINES {
                tail.pop_front();
            }
            tail.push_back(v);
        }
        let mut s = format!("--- last {} stdout lines of {}:\n", tail.len(), self.label);
        for v in tail {
            let mut line = v.to_string();
            if line.len() > 600 {
                line.truncate(600);
                line.push_str("...");
            }
            let _ = writeln!(s, "{line}");
        }
        let _ = write!(
            s,
            "--- stderr tail ({}):\n{}",
            self.stderr_path.display(),
            file_tail(&self.stderr_path, STDERR_TAIL_BYTES)
        );
        s
    }

    /// Waits up to `timeout` for the process to exit by itself.
    pub fn wait_exit(&mut self, timeout: Duration) -> Result<ExitStatus, String> {
        if let Some(s) = self.status {
            return Ok(s);
        }
        let Some(child) = self.child.as_mut() else {
            return Err(format!("{}: no process", self.label));
        };
        match wait_deadline(child, Instant::now() + timeout) {
            Some(s) => {
                self.status = Some(s);
                Ok(s)
            }
            None => Err(format!(
                "{}: did not exit within {timeout:?}\n{}",
                self.label,
                self.context()
            )),
        }
    }

    /// SIGTERM, then waits up to the station's exit bound + [`TERM_GRACE`]; kills if it is
    /// still running. Returns the exit status, or an error if it had to be killed.
    pub fn terminate(&mut self) -> Result<ExitStatus, String> {
        if let Some(s) = self.status {
            return Ok(s);
        }
        let Some(child) = self.child.as_mut() else {
            return Err(format!("{}: no process", self.label));
        };
        let pid = Pid::from_raw(i32::try_from(child.id()).unwrap_or(i32::MAX));
        if let Err(e) = kill(pid, Signal::SIGTERM) {
            eprintln!("harness: SIGTERM to {} failed: {e}", self.label);
        }
        let limit = self.exit_bound() + TERM_GRACE;
        let Some(child) = self.child.as_mut() else {
            return Err(format!("{}: no process", self.label));
        };
        if let Some(s) = wait_deadline(child, Instant::now() + limit) {
            self.status = Some(s);
            return Ok(s);
        }
        let _ = child.kill();
        let s = child.wait().ok();
        self.status = s;
        Err(format!(
            "{}: did not exit within {limit:?} of SIGTERM (killed)\n{}",
            self.label,
            self.context()
        ))
    }

    /// Freezes the process for `d` (SIGSTOP, then SIGCONT), as a host that deschedules the
    /// machine would; the sleep is the freeze being made, not a wait for anything.
    pub fn freeze(&self, d: Duration) -> Result<(), String> {
        let Some(child) = self.child.as_ref() else {
            return Err(format!("{}: no process", self.label));
        };
        let pid = Pid::from_raw(i32::try_from(child.id()).unwrap_or(i32::MAX));
        kill(pid, Signal::SIGSTOP).map_err(|e| format!("SIGSTOP to {}: {e}", self.label))?;
        std::thread::sleep(d);
        kill(pid, Signal::SIGCONT).map_err(|e| format!("SIGCONT to {}: {e}", self.label))
    }

    /// SIGKILL and reap; returns the instant the signal was sent.
    pub fn kill9(&mut self) -> Instant {
        let t = Instant::now();
        if self.status.is_none()
            && let Some(child) = self.child.as_mut()
        {
            let _ = child.kill();
            self.status = child.wait().ok();
        }
        t
    }
}

impl Drop for Station {
    fn drop(&mut self) {
        if self.status.is_none()
            && let Some(child) = self.child.as_mut()
        {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
