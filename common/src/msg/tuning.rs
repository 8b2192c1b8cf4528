//! The online tuner's messages: one report per evaluation window ([`TuningReport`]) and the
//! live tuner's state a few times per second ([`TunerState`]) with the last windows' fates.

use serde::{Deserialize, Serialize};

use super::checks::{InvalidValue, gains_ok, in_range, non_negative, require};

/// Result of one gain-switch decision of the online tuner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SwitchOutcome {
    /// The candidate gains were switched in.
    Switched,
    /// The current gains were kept.
    Kept,
    /// A switch was undone (the new gains did worse on the rig).
    RolledBack,
    /// The candidate was rejected before trying it (e.g. by the shadow model).
    Rejected,
}

/// Online tuner report, one per evaluation window (robot → operator).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuningReport {
    /// Evaluation window index.
    pub window: u64,
    /// Window end time (s, robot clock), >= 0.
    pub t_s: f64,
    /// Gains in use `[kp, ki, kd]`, each finite and >= 0.
    pub gains: [f64; 3],
    /// Candidate gains under evaluation, if any; each finite and >= 0.
    pub candidate: Option<[f64; 3]>,
    /// Integral of squared error on the rig over the window (m²·s), >= 0.
    pub real_ise_m2s: f64,
    /// Same on the shadow model with the candidate (m²·s), >= 0, if evaluated.
    pub shadow_ise_m2s: Option<f64>,
    /// Linear-model estimate of the ISE (m²·s), >= 0.
    pub linear_ise_est_m2s: f64,
    /// What the switch logic decided.
    pub outcome: SwitchOutcome,
    /// Cost evaluations so far.
    pub evaluations: u64,
    /// Candidates rejected so far.
    pub rejected: u64,
}

/// Most window fates a [`TunerState`] carries.
pub const MAX_TUNER_FATES: usize = 8;

/// What became of one window of the real loop in the live tuner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum WindowFate {
    /// Judged: the switch decided this.
    Judged(SwitchOutcome),
    /// Not judged: a search was running when it ended.
    SkippedSearching,
    /// Not judged: the gains changed inside it (a blend).
    SkippedBlend,
    /// Not judged: the servo did not track throughout.
    SkippedNotTracking,
}

/// One finished window in a [`TunerState`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowMark {
    /// Window index.
    pub window: u64,
    /// Its first tick, loop time (s), >= 0.
    pub t0_s: f64,
    /// Its end, loop time (s), >= `t0_s`.
    pub t_s: f64,
    /// What became of it.
    pub fate: WindowFate,
}

/// The live tuner's state, robot → operator a few times per second: the running search
/// and the last windows' fates (several, so that one lost message loses none).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TunerState {
    /// Loop time of the newest sample the tuner has taken (s), >= 0.
    pub t_s: f64,
    /// The loop's period (s), > 0: loop time is `RobotState::tick` times it.
    pub period_s: f64,
    /// The window being searched, if a search runs.
    pub searching: Option<u64>,
    /// Evaluations of the running (else the last) search.
    pub evaluations: u64,
    /// Its budget of evaluations.
    pub budget: u64,
    /// Its best vetted shadow ISE so far (m²·s), >= 0, if it has one.
    pub best_shadow_ise_m2s: Option<f64>,
    /// Windows finished so far.
    pub finished: u64,
    /// Of those, judged.
    pub judged: u64,
    /// The last windows' fates, oldest first, at most [`MAX_TUNER_FATES`].
    pub recent: Vec<WindowMark>,
}

impl TuningReport {
    /// Checks every float (including optional ones) is finite and >= 0.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        non_negative("tuning.t_s", self.t_s)?;
        gains_ok("tuning.gains", &self.gains)?;
        if let Some(c) = &self.candidate {
            gains_ok("tuning.candidate", c)?;
        }
        non_negative("tuning.real_ise_m2s", self.real_ise_m2s)?;
        if let Some(s) = self.shadow_ise_m2s {
            non_negative("tuning.shadow_ise_m2s", s)?;
        }
        non_negative("tuning.linear_ise_est_m2s", self.linear_ise_est_m2s)
    }
}

impl TunerState {
    /// Checks times finite and >= 0 (each window's end at or after its start), the period
    /// > 0, the best ISE >= 0, judged <= finished and at most [`MAX_TUNER_FATES`] fates.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        non_negative("tuner.t_s", self.t_s)?;
        in_range("tuner.period_s", self.period_s, f64::MIN_POSITIVE, 1.0)?;
        if let Some(b) = self.best_shadow_ise_m2s {
            non_negative("tuner.best_shadow_ise_m2s", b)?;
        }
        require("tuner.judged", self.judged <= self.finished)?;
        require("tuner.recent", self.recent.len() <= MAX_TUNER_FATES)?;
        for w in &self.recent {
            non_negative("tuner.recent.t0_s", w.t0_s)?;
            in_range("tuner.recent.t_s", w.t_s, w.t0_s, f64::MAX)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tuning_optional_fields_checked() {
        let mut t = TuningReport {
            window: 0,
            t_s: 0.0,
            gains: [1.0, 0.0, 0.5],
            candidate: Some([1.0, -1.0, 0.0]),
            real_ise_m2s: 0.0,
            shadow_ise_m2s: None,
            linear_ise_est_m2s: 0.0,
            outcome: SwitchOutcome::Kept,
            evaluations: 0,
            rejected: 0,
        };
        assert_eq!(
            t.validate(),
            Err(InvalidValue::OutOfRange {
                field: "tuning.candidate"
            })
        );
        t.candidate = None;
        t.shadow_ise_m2s = Some(f64::NAN);
        assert_eq!(
            t.validate(),
            Err(InvalidValue::NonFinite {
                field: "tuning.shadow_ise_m2s"
            })
        );
        t.shadow_ise_m2s = Some(1.0);
        assert_eq!(t.validate(), Ok(()));
    }
}
