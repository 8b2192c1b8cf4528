//! What the tuner and the switch record: the switch's ledger (the `tuning` event, `tune
//! --ledger`), each judged window's trace (`/robot/shadow`), each window the tuner did not
//! judge and why (the `window_skipped` event), and the count of both over a run.

use serde::{Deserialize, Serialize};

use super::Gains;
use super::float::{nan_if_null, nan_if_null_vec};
use crate::msg::SwitchOutcome;

/// A real loop's window is "moving" when its reference spans more than this \[m\]
/// (peak to peak): a window the operator held still says little about the gains.
pub const MOVING_SPAN_M: f64 = 1e-3;

/// Why the live tuner did not judge a finished window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkipReason {
    /// A search was running when the window ended (after each search the tuner judges the
    /// newest window, and those that ended meanwhile are passed over).
    Searching,
    /// The gains changed inside it: a blend, a switch or a rollback being applied.
    Blend,
    /// The servo did not track throughout: a stop, a fault, no command authority.
    NotTracking,
}

impl SkipReason {
    /// Every reason, in a fixed order.
    pub const ALL: [SkipReason; 3] = [Self::Searching, Self::Blend, Self::NotTracking];

    /// A short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::Searching => "search running",
            Self::Blend => "blend or switch in the window",
            Self::NotTracking => "not tracking",
        }
    }
}

impl From<SkipReason> for crate::msg::WindowFate {
    fn from(r: SkipReason) -> Self {
        match r {
            SkipReason::Searching => Self::SkippedSearching,
            SkipReason::Blend => Self::SkippedBlend,
            SkipReason::NotTracking => Self::SkippedNotTracking,
        }
    }
}

/// A window the live tuner did not judge.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowSkipped {
    /// The window's number.
    pub window: u64,
    /// Its start \[s, robot clock\].
    pub t0_s: f64,
    /// Its end \[s\].
    pub t_s: f64,
    /// Whether its reference moved ([`MOVING_SPAN_M`]).
    pub moving: bool,
    /// Why it was not judged.
    pub reason: SkipReason,
}

/// A partial window the live tuner dropped: the gains changed inside it (a blend), and the
/// window restarted on the first tick with the new gains; or the reference started to move
/// after standing still, and the first window of motion began there.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowRestarted {
    /// The number the restarted window keeps.
    pub window: u64,
    /// The dropped part's start \[s, robot clock\].
    pub t0_s: f64,
    /// The tick the gains changed, or the motion started \[s\].
    pub t_s: f64,
}

/// The live tuner's windows over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WindowCounts {
    /// Windows that ended.
    pub finished: u64,
    /// Of them, those whose reference moved.
    pub moving: u64,
    /// Windows judged (searched, then decided by the switch).
    pub judged: u64,
    /// Of them, those whose reference moved.
    pub judged_moving: u64,
    /// Skipped: a search was running.
    pub skipped_searching: u64,
    /// Skipped: the gains changed inside the window.
    pub skipped_blend: u64,
    /// Skipped: the servo did not track throughout.
    pub skipped_not_tracking: u64,
    /// Partial windows dropped because the gains changed inside them (a blend: the window
    /// restarts on the first tick with the new gains) or because the motion started after
    /// a rest (the first window of motion begins there). Not in `finished`.
    #[serde(default)]
    pub restarted: u64,
}

impl WindowCounts {
    /// Counts one skipped window.
    pub fn skip(&mut self, w: &WindowSkipped) {
        self.finished += 1;
        self.moving += u64::from(w.moving);
        match w.reason {
            SkipReason::Searching => self.skipped_searching += 1,
            SkipReason::Blend => self.skipped_blend += 1,
            SkipReason::NotTracking => self.skipped_not_tracking += 1,
        }
    }

    /// Counts one judged window.
    pub fn judge(&mut self, moving: bool) {
        self.finished += 1;
        self.judged += 1;
        self.moving += u64::from(moving);
        self.judged_moving += u64::from(moving);
    }

    /// Skipped for `reason`.
    pub fn skipped(&self, reason: SkipReason) -> u64 {
        match reason {
            SkipReason::Searching => self.skipped_searching,
            SkipReason::Blend => self.skipped_blend,
            SkipReason::NotTracking => self.skipped_not_tracking,
        }
    }

    /// The share of the moving windows that were judged; `None` without a moving window.
    pub fn judged_moving_frac(&self) -> Option<f64> {
        (self.moving > 0).then(|| self.judged_moving as f64 / self.moving as f64)
    }

    /// One line: judged out of finished, and the skips by reason.
    pub fn line(&self) -> String {
        let mut s = format!("{} of {} windows judged", self.judged, self.finished);
        if let Some(f) = self.judged_moving_frac() {
            s += &format!(
                " ({} of {} while moving, {:.0} %)",
                self.judged_moving,
                self.moving,
                100.0 * f
            );
        }
        let skips: Vec<String> = SkipReason::ALL
            .iter()
            .filter(|r| self.skipped(**r) > 0)
            .map(|r| format!("{} {}", self.skipped(*r), r.name()))
            .collect();
        if !skips.is_empty() {
            s += &format!("; skipped: {}", skips.join(", "));
        }
        if self.restarted > 0 {
            s += &format!(
                "; {} partial windows restarted after a gain change or at a start of motion",
                self.restarted
            );
        }
        s
    }
}

/// True when `reference_m` spans more than [`MOVING_SPAN_M`].
pub fn moving(reference_m: &[f64]) -> bool {
    let (lo, hi) = reference_m
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(*v), hi.max(*v))
        });
    hi - lo > MOVING_SPAN_M
}

/// What disturbs the loop at a known time: where the time-to-improvement figures count from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisturbanceKind {
    /// The reference starts to move.
    MotionStart,
    /// The supply pressure changes.
    Supply,
    /// The load on the slider changes.
    Load,
}

/// A disturbance of the loop at a known time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Disturbance {
    /// When it begins \[s, loop time\].
    pub at_s: f64,
    /// What it is.
    pub kind: DisturbanceKind,
    /// What it does, for tables ("supply to 50 % over 0.5 s").
    pub label: String,
}

/// One line of the switch's ledger.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LedgerEntry {
    /// Window number the decision was made on (for a forced proposal: the last window seen,
    /// 0 before any).
    pub window: u64,
    /// Time of the decision \[s\].
    pub t_s: f64,
    /// Gains the real loop was using at `t_s`, before the decision.
    pub from: Gains,
    /// Target gains after the decision (equal to the previous target unless switched or
    /// rolled back).
    pub to: Gains,
    /// The real loop's ISE over the window [m²·s] (NaN for a forced proposal: no report).
    #[serde(deserialize_with = "nan_if_null")]
    pub real_ise_m2s: f64,
    /// Shadow ISE of the candidate considered [m²·s], if there was one.
    pub shadow_ise_m2s: Option<f64>,
    /// Shadow estimate of the linear gains' ISE over the window [m²·s] (NaN when forced).
    #[serde(deserialize_with = "nan_if_null")]
    pub linear_ise_est_m2s: f64,
    /// What was decided.
    pub outcome: SwitchOutcome,
    /// Why, with the numbers.
    pub reason: String,
}

/// One judged window as the recording keeps it (topic `/robot/shadow`): the reference, the
/// rig's measured position and the shadow simulator's position with the same gains, every
/// few ticks (`dt_s`), and the search's convergence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShadowWindow {
    /// Window index.
    pub window: u64,
    /// Loop time of the window's first tick \[s\].
    pub t0_s: f64,
    /// Time between samples \[s\].
    pub dt_s: f64,
    /// Gains the real loop ran the window with, which the shadow re-ran `[k1, k2, k3]`.
    pub gains: [f64; 3],
    /// Reference \[m\].
    #[serde(deserialize_with = "nan_if_null_vec")]
    pub ref_m: Vec<f64>,
    /// Measured position on the rig \[m\].
    #[serde(deserialize_with = "nan_if_null_vec")]
    pub real_m: Vec<f64>,
    /// Shadow position \[m\] (shorter than `ref_m` when the shadow diverged).
    #[serde(deserialize_with = "nan_if_null_vec")]
    pub shadow_m: Vec<f64>,
    /// The shadow's ISE with those gains [m²·s] (None: rejected by the filtration).
    pub shadow_ise_m2s: Option<f64>,
    /// The rig's ISE over the window [m²·s].
    #[serde(deserialize_with = "nan_if_null")]
    pub real_ise_m2s: f64,
    /// `[evaluations, best ISE so far]` after each batch of the search that improved on a
    /// finite cost (empty: no search).
    #[serde(default)]
    pub convergence: Vec<[f64; 2]>,
}

/// A judged window as the search saw it (topic `/robot/window`): enough to judge it again
/// offline (`teleop_robot::tuning::offline::replay`) and get the same candidate and decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JudgedWindow {
    /// Window index.
    pub window: u64,
    /// Loop time of its first tick \[s\].
    pub t0_s: f64,
    /// The state observer's estimate at its start: spool signal \[V\], spool rate [V/s], piston
    /// position \[m\], velocity [m/s], chamber pressures p1, p2 \[Pa\], LuGre bristle \[m\].
    pub initial_state: [f64; 7],
    /// The real controller's integral at its start \[V\].
    pub pid_integral_v: f64,
    /// Its filtered error derivative [m/s].
    pub pid_derivative_mps: f64,
    /// Its last error \[m\] (None: no update yet).
    pub pid_last_error_m: Option<f64>,
    /// The controller's commands still on their way to the valve at its start, oldest first
    /// \[V\] (the plant file's `[drive]` delay; absent in older recordings: none).
    #[serde(default)]
    pub drive_pending_v: Vec<f64>,
    /// The amplifier's output at its start \[V\] (absent in older recordings: 0).
    #[serde(default)]
    pub drive_out_v: f64,
    /// Reference per tick \[m\].
    pub reference_m: Vec<f64>,
    /// Measured supply pressure per tick \[Pa\].
    pub ps_pa: Vec<f64>,
    /// Measured contact force per tick \[N\].
    pub fext_n: Vec<f64>,
    /// The rig's ISE over the window [m²·s].
    #[serde(deserialize_with = "nan_if_null")]
    pub real_ise_m2s: f64,
    /// Loop time of the decision \[s\].
    pub decided_at_s: f64,
    /// The switch's target gains when it was judged (the gains the window ran with).
    pub gains: Gains,
    /// The search's warm starts, the first members of its initial population (absent in
    /// older recordings: none).
    #[serde(default)]
    pub warm_starts: Vec<Gains>,
    /// The search's evaluation budget (absent in older recordings: the station's setting).
    #[serde(default)]
    pub budget_evals: Option<u64>,
    /// The search ended at its deadline after this many evaluations, keeping its best (None,
    /// and absent in older recordings: it ended by its own rule or its budget).
    #[serde(default)]
    pub deadline_evals: Option<u64>,
}

#[cfg(test)]
mod window_tests {
    use super::*;

    #[test]
    fn counts_add_up_and_read_as_a_line() {
        let mut c = WindowCounts::default();
        c.judge(true);
        c.judge(false);
        for (i, reason) in [
            SkipReason::Searching,
            SkipReason::Searching,
            SkipReason::Blend,
        ]
        .into_iter()
        .enumerate()
        {
            c.skip(&WindowSkipped {
                window: i as u64,
                t0_s: 0.0,
                t_s: 2.0,
                moving: true,
                reason,
            });
        }
        assert_eq!(
            (c.finished, c.moving, c.judged, c.judged_moving),
            (5, 4, 2, 1)
        );
        assert_eq!(c.skipped(SkipReason::Searching), 2);
        assert_eq!(c.judged_moving_frac(), Some(0.25));
        assert_eq!(
            c.line(),
            "2 of 5 windows judged (1 of 4 while moving, 25 %); skipped: 2 search running, \
             1 blend or switch in the window"
        );
        assert_eq!(WindowCounts::default().judged_moving_frac(), None);
    }

    #[test]
    fn a_window_moves_when_its_reference_spans_a_millimetre() {
        assert!(!moving(&[0.1, 0.1005, 0.1]));
        assert!(moving(&[0.1, 0.1011]));
        assert!(!moving(&[]));
    }

    #[test]
    fn the_skip_event_reads_back() {
        let w = WindowSkipped {
            window: 3,
            t0_s: 4.0,
            t_s: 6.0,
            moving: true,
            reason: SkipReason::NotTracking,
        };
        let v = serde_json::to_value(w).unwrap();
        assert_eq!(v["reason"], "not_tracking");
        assert_eq!(serde_json::from_value::<WindowSkipped>(v).unwrap(), w);
    }
}
