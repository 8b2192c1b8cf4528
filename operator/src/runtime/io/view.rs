//! The terminal UI's snapshot ([`UiView`]) as the publisher fills it, and the line that shows
//! the shadow's model.

use teleop_common::link::monitor::LinkStats;
use teleop_common::msg::{
    ModelOutcome, ModelReport, ModelSource, SafetyReason, TunerState, TuningReport,
};
use teleop_common::telemetry::RecordSink;

use super::super::chart;
use super::super::trace::opt;
use super::Io;
#[cfg(doc)]
use crate::ui::UiView;

impl Io {
    /// The UI's snapshot.
    pub(super) fn fill_view(
        &mut self,
        now_s: f64,
        st: &LinkStats,
        alive: bool,
        tuning: Option<&TuningReport>,
        model: Option<&(f64, ModelReport)>,
        tuner: Option<&TunerState>,
    ) {
        if let Some(t) = tuner {
            self.chart.merge(t);
        }
        let chart = self
            .chart
            .view(tuner.map_or(chart::DEFAULT_PERIOD_S, |t| t.period_s));
        if self.p.rec.as_ref().is_some_and(RecordSink::failed) && !self.rec_fail_noted {
            self.rec_fail_noted = true;
            self.note(format!(
                "{now_s:.1} s RECORDING FAILED (see the log): nothing more is recorded"
            ));
        }
        if self.newest.is_some_and(|s| s.device_fault) {
            self.note(format!(
                "{now_s:.1} s haptic device fault: commands sent with the deadman released"
            ));
        }
        let newest = self.newest;
        let Ok(mut v) = self.p.view.lock() else {
            return;
        };
        let rs = newest.and_then(|s| s.state);
        v.t_s = newest.map_or(0.0, |s| s.t_s);
        v.link_state = format!("{:?}", st.state);
        v.robot_alive = alive;
        v.rtt_p50_ms = opt(st.rtt_p50_us * 1e-3).filter(|_| st.received > 0);
        v.rtt_p99_ms = opt(st.rtt_p99_us * 1e-3).filter(|_| st.received > 0);
        v.loss_frac = opt(st.loss_frac);
        v.stale_ms = opt(st.stale_ms);
        v.setpoint_m = newest.map(|s| s.cmd.setpoint_pos_m);
        v.robot_pos_m = rs.map(|(s, _)| s.pos_m);
        v.force_hand_n = newest.map_or(0.0, |s| s.force_hand_n);
        v.force_status = newest.map_or(String::new(), |s| format!("{:?}", s.force.status));
        v.passivity_active = newest.is_some_and(|s| s.pc.damping_n_s_per_m > 0.0);
        v.robot_force_n = rs.map(|(s, _)| s.force_n);
        v.gains = rs.map(|(s, _)| s.gains);
        v.tuner = chart::tuner_line(tuner, tuning);
        v.chart = chart;
        v.model = model.map(|(at_s, m)| model_line(m, now_s - at_s));
        v.safety_state = rs.map_or(String::new(), |(s, _)| format!("{:?}", s.safety));
        // No reason (armed, tracking) shows nothing under the state, not "None".
        v.safety_reason = rs
            .filter(|(s, _)| s.safety_reason != SafetyReason::None)
            .map_or(String::new(), |(s, _)| format!("{:?}", s.safety_reason));
        v.deadman = newest.is_some_and(|s| s.sp.deadman);
        v.clutch = newest.is_some_and(|s| s.sp.clutch);
        v.enabled = newest.is_some_and(|s| s.enabled);
        v.messages.clone_from(&self.messages);
    }
}

/// A report older than this many of its windows (and at least [`MODEL_STALE_MIN_S`]) is
/// shown as stale: the robot has stopped re-identifying (the servo not tracking: a stop, a hold) or its reports
/// are not arriving.
const MODEL_STALE_WINDOWS: f64 = 3.0;

/// The least age of a stale report \[s\].
const MODEL_STALE_MIN_S: f64 = 6.0;

/// The UI's line for the shadow's model: where it came from, whether it is re-identified
/// (and stale when no update has come for a while: `age_s` since the newest one arrived), its
/// version and the values the shadow runs, by their short names (`leakage.li_m3_per_s_pa` →
/// `li`).
pub(super) fn model_line(m: &ModelReport, age_s: f64) -> String {
    let source = match m.source {
        ModelSource::Nominal => "nominal",
        ModelSource::Identified => "identified",
    };
    if m.outcome == ModelOutcome::Fixed {
        return if m.reidentifying {
            format!(
                "{source}, re-identifying: waiting for {:.0} s of tracking",
                m.window_s
            )
        } else {
            format!("{source}, fixed (re-identification off)")
        };
    }
    let stale_s = (MODEL_STALE_WINDOWS * m.window_s).max(MODEL_STALE_MIN_S);
    let state = if age_s > stale_s {
        format!("stale ({age_s:.0} s without an update)")
    } else {
        match m.outcome {
            ModelOutcome::Swapped => "re-identifying, swapped".to_owned(),
            ModelOutcome::Kept => "re-identifying, kept".to_owned(),
            ModelOutcome::Skipped => "re-identifying, window skipped".to_owned(),
            ModelOutcome::Fixed => "fixed".to_owned(),
        }
    };
    let values: Vec<String> = m
        .params
        .iter()
        .map(|p| {
            let name = p.key.rsplit('.').next().unwrap_or(&p.key);
            let short = name.split('_').next().unwrap_or(name);
            format!("{short} {:.3e}", p.shadow)
        })
        .collect();
    format!(
        "{source} v{} {state}, update {}: {}",
        m.version,
        m.update,
        values.join(" ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::msg::ModelParam;

    #[test]
    fn model_line_names_the_state_and_the_shadows_values() {
        let m = ModelReport {
            t_s: 10.0,
            update: 5,
            version: 2,
            outcome: ModelOutcome::Swapped,
            source: ModelSource::Identified,
            reidentifying: true,
            window_s: 2.0,
            busy_ms: 12.0,
            params: vec![
                ModelParam {
                    key: "leakage.li_m3_per_s_pa".into(),
                    value: 1.3e-12,
                    q025: 1.2e-12,
                    q975: 1.4e-12,
                    shadow: 1.3e-12,
                },
                ModelParam {
                    key: "friction.kv_n_s_per_m".into(),
                    value: 60.0,
                    q025: 20.0,
                    q975: 120.0,
                    shadow: 54.9,
                },
            ],
        };
        assert_eq!(
            model_line(&m, 0.5),
            "identified v2 re-identifying, swapped, update 5: li 1.300e-12 kv 5.490e1"
        );
        // Three windows of 2 s, but at least 6 s: stale after 6 s.
        assert!(model_line(&m, 5.9).contains("re-identifying"));
        assert!(model_line(&m, 6.1).starts_with("identified v2 stale (6 s without an update)"));
        let long = ModelReport {
            window_s: 4.0,
            ..m.clone()
        };
        assert!(model_line(&long, 11.0).contains("re-identifying"));
        assert!(model_line(&long, 12.5).contains("stale"));
        let fixed = ModelReport {
            outcome: ModelOutcome::Fixed,
            source: ModelSource::Nominal,
            reidentifying: false,
            ..m.clone()
        };
        // Never stale: nothing is expected.
        assert_eq!(
            model_line(&fixed, 1e6),
            "nominal, fixed (re-identification off)"
        );
        let waiting = ModelReport {
            reidentifying: true,
            ..fixed
        };
        assert_eq!(
            model_line(&waiting, 1e6),
            "nominal, re-identifying: waiting for 2 s of tracking"
        );
    }
}
