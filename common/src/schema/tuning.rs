//! What the tuner and the switch record: the switch's ledger (the `tuning` event, `tune
//! --ledger`) and each judged window's trace (`/robot/shadow`).

use serde::{Deserialize, Serialize};

use super::Gains;
use super::float::{nan_if_null, nan_if_null_vec};
use crate::msg::SwitchOutcome;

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
}
