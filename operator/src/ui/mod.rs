//! The operator station's terminal UI (ratatui).
//!
//! The runtime fills a plain [`UiView`] snapshot about 20 times per second and hands it to
//! [`draw`] (through [`TerminalUi::draw`] on a real terminal). Keys are mapped to [`UiAction`]s
//! by [`action_for`], which [`TerminalUi::poll_action`] applies to crossterm's events.
//!
//! The screen is one page: a header (station, time, device), a LINK panel, a ROBOT panel, a
//! SAFETY panel, a HAND FORCE panel, the last few messages and a footer with the keys. Below
//! [`FULL_MIN_WIDTH`]×[`FULL_MIN_HEIGHT`] cells it falls back to a compact page of plain lines,
//! the safety state first. Unknown values (`None`, NaN, ±∞) show as "—", never as 0, and no
//! input (any number, any string, any terminal size down to 0×0) makes [`draw`] panic.
//!
//! [`TerminalUi`] owns the real terminal: raw mode, the alternate screen and a hidden cursor,
//! all restored by its `Drop` (also when a panic unwinds through its owner, and, through a
//! panic hook like the one `ratatui::init` installs, before any panic message is printed).
//!
//! Files: `format` (every number and label through one helper, unknown values "—"), `draw`
//! (pure drawing of a [`UiView`] into a frame), `terminal` (the real terminal and its
//! restoration).

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};

mod chart;
mod draw;
mod format;
mod terminal;
#[cfg(test)]
mod tests;

pub use self::draw::draw;
pub use self::terminal::{TerminalUi, UiError};

/// Shown for every unknown value (`None`, NaN, ±∞, empty text).
pub const UNKNOWN: &str = "—";

/// Narrowest terminal that gets the full page with panels; narrower ones get the compact page.
pub const FULL_MIN_WIDTH: u16 = 64;

/// Lowest terminal that gets the full page with panels; lower ones get the compact page.
pub const FULL_MIN_HEIGHT: u16 = 20;

/// One snapshot of everything the screen shows, filled by the operator runtime ~20 times per
/// second. Plain data: the UI never reaches into the runtime.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UiView {
    /// Station time (s).
    pub t_s: f64,
    /// The haptic device, e.g. "simulated PHANTOM Premium 1.5".
    pub device_name: String,
    /// Link health: "Healthy" | "Degraded" | "Lost" | "" (not known yet).
    pub link_state: String,
    /// The robot's liveliness token is seen.
    pub robot_alive: bool,
    /// Round-trip time, median (ms).
    pub rtt_p50_ms: Option<f64>,
    /// Round-trip time, 99th percentile (ms).
    pub rtt_p99_ms: Option<f64>,
    /// Fraction of setpoints lost, 0..1.
    pub loss_frac: Option<f64>,
    /// Age of the newest robot state (ms).
    pub stale_ms: Option<f64>,
    /// The setpoint sent to the robot (m).
    pub setpoint_m: Option<f64>,
    /// The robot's measured position (m).
    pub robot_pos_m: Option<f64>,
    /// The slider's stroke (m): positions run 0..stroke on the gauge.
    pub stroke_m: f64,
    /// Force rendered in the operator's hand (N, signed).
    pub force_hand_n: f64,
    /// The device's peak force limit (N).
    pub force_limit_n: f64,
    /// The device's continuous force rating (N).
    pub force_continuous_n: f64,
    /// Force rendering status: "Rendering" | "Clamped" | "Faded".
    pub force_status: String,
    /// The passivity controller is adding damping right now.
    pub passivity_active: bool,
    /// The robot's sensed contact force (N).
    pub robot_force_n: Option<f64>,
    /// The robot's active gains K1, K2, K3.
    pub gains: Option<[f64; 3]>,
    /// One line of tuner progress, e.g. "searching window 12: best shadow ISE ...".
    pub tuner: Option<String>,
    /// The ROBOT panel's chart of the last [`CHART_SPAN_S`].
    pub chart: ChartView,
    /// One line on the shadow's online re-identification (None: no report has come).
    pub model: Option<String>,
    /// The robot's safety state: "Armed" | "Stopping" | "Holding" | "Disarmed" | "Faulted" ...
    pub safety_state: String,
    /// Why the robot is in that state, e.g. "StaleCommand", "OperatorStop", or "".
    pub safety_reason: String,
    /// The deadman (stylus button) is pressed.
    pub deadman: bool,
    /// The clutch is held (indexing).
    pub clutch: bool,
    /// The UI's own enable (see [`UiAction::Arm`]).
    pub enabled: bool,
    /// Warnings and events, newest last; the screen shows the last few.
    pub messages: Vec<String>,
}

/// How much of the past the ROBOT panel's chart shows \[s\].
pub const CHART_SPAN_S: f64 = 10.0;

/// What became of a tuner window, as the chart colours it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum WindowKind {
    /// Judged: the gains were kept (or the candidate rejected).
    Judged,
    /// Judged: better gains were switched in.
    Switched,
    /// Judged: a switch was undone.
    RolledBack,
    /// Not judged (a search was running, a blend, not tracking).
    Skipped,
}

/// One tuner window on the chart's time axis (robot loop time, s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChartWindow {
    /// Its start \[s\].
    pub t0_s: f64,
    /// Its end \[s\].
    pub t_s: f64,
    /// What became of it.
    pub kind: WindowKind,
}

/// The ROBOT panel's chart: setpoint against position with the tracking error, and the
/// tuner's windows, on the robot's loop time. Empty: no chart.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChartView {
    /// `[t_s, setpoint_m, pos_m]` in time order.
    pub points: Vec<[f64; 3]>,
    /// The tuner's finished windows, in time order.
    pub windows: Vec<ChartWindow>,
}

/// What a key asks the station to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum UiAction {
    /// Arm / enable (`a`).
    Arm,
    /// Stop (`s`, space).
    Stop,
    /// Quit the station (`q`, Esc, Ctrl-C).
    Quit,
}

/// Maps a key to its action: `a`/`A` → [`UiAction::Arm`], `s`/`S`/space → [`UiAction::Stop`],
/// `q`/`Q`/Esc/Ctrl-C → [`UiAction::Quit`]. Only presses count (releases and auto-repeats are
/// ignored). Stop is taken with any modifier held (it must never be swallowed); Arm and `q`
/// are not taken with Ctrl or Alt held, so a stray chord cannot arm the robot.
#[must_use]
pub fn action_for(key: KeyEvent) -> Option<UiAction> {
    if key.kind != KeyEventKind::Press {
        return None;
    }
    let chord = key
        .modifiers
        .intersects(KeyModifiers::CONTROL | KeyModifiers::ALT);
    match key.code {
        KeyCode::Char('s' | 'S' | ' ') => Some(UiAction::Stop),
        KeyCode::Char('c' | 'C') if key.modifiers.contains(KeyModifiers::CONTROL) => {
            Some(UiAction::Quit)
        }
        KeyCode::Esc => Some(UiAction::Quit),
        KeyCode::Char('q' | 'Q') if !chord => Some(UiAction::Quit),
        KeyCode::Char('a' | 'A') if !chord => Some(UiAction::Arm),
        _ => None,
    }
}
