//! How long the harness waits for a station: to arm, and to end after a stop request (the
//! stations' own bounds, read from the shipped configuration files, and a grace on top).

use std::path::Path;
use std::sync::OnceLock;
use std::time::Duration;

/// On top of a station's own exit bound, how long
/// [`Station::terminate`](super::Station::terminate) waits before it kills: the stations
/// bound their exit themselves (`[shutdown]` of robot.toml, `exit_ms` of operator.toml); this
/// only covers the signal's delivery and the process's own end on a loaded machine, and a
/// station that needs it is late (the shutdown tests assert the bound).
pub const TERM_GRACE: Duration = Duration::from_secs(3);

/// How long a station may take from its start to its link being up, and from the operator's
/// start to the robot arming: the link Healthy for 500 ms, the deadman press (a patient
/// operator's re-press 1.8 s later if the robot did not arm), the Zenoh session set-up;
/// generous. The secured link's tests allow more for the TLS handshake.
pub const ARM_TIMEOUT: Duration = Duration::from_secs(10);

/// The stations' own bounds on their end after a stop request, read from the shipped
/// `deploy/config/robot.toml` (`[shutdown] max_stop_ms`, `exit_ms`) and
/// `deploy/config/operator.toml` (`exit_ms`): what the harness waits for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExitBounds {
    /// Robot: most time from a request to the valve centred.
    pub robot_stop: Duration,
    /// Robot: most time from the valve centred to the exit.
    pub robot_exit: Duration,
    /// Operator: most time from a request to the exit.
    pub operator_exit: Duration,
}

impl ExitBounds {
    /// The robot's bound from a request to its exit.
    pub fn robot_total(&self) -> Duration {
        self.robot_stop + self.robot_exit
    }
}

/// The shipped bounds (read once; the defaults the stations run with in these tests).
pub fn exit_bounds() -> Result<ExitBounds, String> {
    static BOUNDS: OnceLock<Result<ExitBounds, String>> = OnceLock::new();
    BOUNDS
        .get_or_init(|| {
            let root = Path::new(env!("CARGO_MANIFEST_DIR"))
                .parent()
                .ok_or("CARGO_MANIFEST_DIR has no parent")?;
            let ms = |file: &str, pointer: &[&str]| -> Result<Duration, String> {
                let path = root.join("deploy/config").join(file);
                let text = std::fs::read_to_string(&path)
                    .map_err(|e| format!("reading {}: {e}", path.display()))?;
                let doc: toml::Value =
                    toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
                let v = pointer
                    .iter()
                    .try_fold(&doc, |v, k| v.get(k))
                    .and_then(toml::Value::as_float)
                    .ok_or_else(|| format!("{}: no {}", path.display(), pointer.join(".")))?;
                Ok(Duration::from_secs_f64(v * 1e-3))
            };
            Ok(ExitBounds {
                robot_stop: ms("robot.toml", &["shutdown", "max_stop_ms"])?,
                robot_exit: ms("robot.toml", &["shutdown", "exit_ms"])?,
                operator_exit: ms("operator.toml", &["exit_ms"])?,
            })
        })
        .clone()
}
