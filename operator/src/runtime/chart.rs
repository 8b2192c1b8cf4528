//! What the UI's ROBOT panel charts and its tuner line, from the robot's messages: the last
//! seconds of robot states (decimated) and the tuner's window fates, on the robot's loop
//! time (its tick times its period). Pure: messages in, [`ChartView`] and text out.

use std::collections::VecDeque;

use teleop_common::msg::{RobotState, SwitchOutcome, TunerState, TuningReport, WindowFate};

use crate::ui::{CHART_SPAN_S, ChartView, ChartWindow, WindowKind};

/// The loop period the chart assumes until a tuner state gives the robot's own \[s\].
pub const DEFAULT_PERIOD_S: f64 = 1e-3;

/// One chart point every this many robot ticks (20: 50 points per second at 1 kHz).
pub const EVERY_TICKS: u64 = 20;

/// Most points kept (more than [`CHART_SPAN_S`] at any period from 0.5 ms up).
pub const MAX_POINTS: usize = 1024;

/// Most window fates kept.
pub const MAX_WINDOWS: usize = 64;

/// The chart's memory.
#[derive(Debug, Default)]
pub struct ChartHistory {
    /// `(tick, setpoint_m, pos_m)`, time order.
    points: VecDeque<(u64, f64, f64)>,
    /// Window fates by window number, time order.
    windows: VecDeque<(u64, f64, f64, WindowFate)>,
}

impl ChartHistory {
    /// Takes a robot state (one every [`EVERY_TICKS`] ticks is kept). A tick before the
    /// newest kept (a restarted robot) starts the chart afresh.
    pub fn push_state(&mut self, st: &RobotState) {
        if let Some(&(last, _, _)) = self.points.back() {
            if st.tick < last {
                self.points.clear();
                self.windows.clear();
            } else if st.tick < last.saturating_add(EVERY_TICKS) {
                return;
            }
        }
        if self.points.len() == MAX_POINTS {
            self.points.pop_front();
        }
        self.points
            .push_back((st.tick, st.setpoint_pos_m, st.pos_m));
    }

    /// Takes the fates a tuner state carries; those already known are left as they are.
    pub fn merge(&mut self, t: &TunerState) {
        for m in &t.recent {
            if self.windows.iter().any(|w| w.0 == m.window) {
                continue;
            }
            if self.windows.len() == MAX_WINDOWS {
                self.windows.pop_front();
            }
            let at = self
                .windows
                .iter()
                .position(|w| w.0 > m.window)
                .unwrap_or(self.windows.len());
            self.windows.insert(at, (m.window, m.t0_s, m.t_s, m.fate));
        }
    }

    /// The chart, with loop time = tick × `period_s`.
    pub fn view(&self, period_s: f64) -> ChartView {
        let period_s = if period_s.is_finite() && period_s > 0.0 {
            period_s
        } else {
            DEFAULT_PERIOD_S
        };
        let newest_s = self.points.back().map_or(0.0, |p| p.0 as f64 * period_s);
        let from_s = newest_s - CHART_SPAN_S;
        ChartView {
            points: self
                .points
                .iter()
                .map(|&(tick, sp, pos)| [tick as f64 * period_s, sp, pos])
                .filter(|p| p[0] >= from_s)
                .collect(),
            windows: self
                .windows
                .iter()
                .filter(|w| w.2 >= from_s)
                .map(|&(_, t0_s, t_s, fate)| ChartWindow {
                    t0_s,
                    t_s,
                    kind: kind(fate),
                })
                .collect(),
        }
    }
}

/// How the chart colours a fate.
pub fn kind(fate: WindowFate) -> WindowKind {
    match fate {
        WindowFate::Judged(SwitchOutcome::Switched) => WindowKind::Switched,
        WindowFate::Judged(SwitchOutcome::RolledBack) => WindowKind::RolledBack,
        WindowFate::Judged(SwitchOutcome::Kept | SwitchOutcome::Rejected) => WindowKind::Judged,
        WindowFate::SkippedSearching
        | WindowFate::SkippedBlend
        | WindowFate::SkippedNotTracking => WindowKind::Skipped,
    }
}

fn outcome_text(o: SwitchOutcome) -> &'static str {
    match o {
        SwitchOutcome::Switched => "switched",
        SwitchOutcome::Kept => "kept",
        SwitchOutcome::RolledBack => "rolled back",
        SwitchOutcome::Rejected => "candidate rejected",
    }
}

/// The UI's tuner line: the running search (its window, best shadow ISE so far and
/// evaluations), the windows judged, and the last decision; from the last tuning report
/// alone when no tuner state has come; `None` when neither has.
pub fn tuner_line(state: Option<&TunerState>, last: Option<&TuningReport>) -> Option<String> {
    let Some(t) = state else {
        return last.map(|r| {
            format!(
                "window {}: {}, real ISE {:.3e} m²s, {} evaluations",
                r.window,
                outcome_text(r.outcome),
                r.real_ise_m2s,
                r.evaluations
            )
        });
    };
    let mut parts = Vec::new();
    match t.searching {
        Some(w) => parts.push(format!(
            "searching window {w}: best shadow ISE {} after {} of {} evaluations",
            t.best_shadow_ise_m2s
                .map_or_else(|| "—".to_owned(), |b| format!("{b:.3e} m²s")),
            t.evaluations,
            t.budget
        )),
        None => parts.push("waiting for a window".to_owned()),
    }
    parts.push(format!("{} of {} windows judged", t.judged, t.finished));
    let decided = t
        .recent
        .iter()
        .rev()
        .find_map(|m| match m.fate {
            WindowFate::Judged(o) => Some((m.window, o)),
            _ => None,
        })
        .or(last.map(|r| (r.window, r.outcome)));
    if let Some((w, o)) = decided {
        parts.push(format!("last: window {w} {}", outcome_text(o)));
    }
    Some(parts.join("; "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::msg::WindowMark;

    fn state(tick: u64, sp: f64, pos: f64) -> RobotState {
        use teleop_common::msg::{SafetyReason, SafetyState};
        RobotState {
            seq: tick,
            t_ns: tick * 1_000_000,
            tick,
            echo_seq: 0,
            echo_sent_ns: 0,
            hold_ns: 0,
            echo_session_id: 0,
            pos_m: pos,
            vel_mps: 0.0,
            setpoint_pos_m: sp,
            force_n: 0.0,
            force_saturated: false,
            p1_pa: 5e6,
            p2_pa: 5e6,
            u_v: 0.0,
            us_v: 0.0,
            ps_pa: 7e6,
            gains: [0.0; 3],
            safety: SafetyState::Armed,
            safety_reason: SafetyReason::None,
            authority_session_id: 0,
        }
    }

    fn tuner(searching: Option<u64>, recent: Vec<WindowMark>) -> TunerState {
        TunerState {
            t_s: 20.0,
            period_s: 2e-3,
            searching,
            evaluations: 480,
            budget: 1200,
            best_shadow_ise_m2s: Some(1.234e-5),
            finished: 9,
            judged: 8,
            recent,
        }
    }

    fn mark(window: u64, fate: WindowFate) -> WindowMark {
        WindowMark {
            window,
            t0_s: 2.0 * window as f64,
            t_s: 2.0 * (window + 1) as f64,
            fate,
        }
    }

    #[test]
    fn states_are_decimated_and_timed_by_the_robots_period() {
        let mut h = ChartHistory::default();
        for tick in 0..20_000 {
            h.push_state(&state(tick, 0.5, 0.49));
        }
        // One point per 20 ticks; at 2 ms a tick, the last 10 s are 250 points.
        let v = h.view(2e-3);
        assert_eq!(v.points.len(), 251);
        let last = v.points.last().unwrap();
        assert!((last[0] - 19_980.0 * 2e-3).abs() < 1e-9);
        assert_eq!((last[1], last[2]), (0.5, 0.49));
        // A robot that restarted (its tick went back) starts the chart again.
        h.push_state(&state(5, 0.3, 0.3));
        assert_eq!(h.view(1e-3).points.len(), 1);
    }

    #[test]
    fn fates_are_merged_once_each_in_window_order_and_coloured() {
        let mut h = ChartHistory::default();
        h.push_state(&state(10_000, 0.5, 0.5));
        let first = tuner(
            None,
            vec![
                mark(3, WindowFate::Judged(SwitchOutcome::Kept)),
                mark(4, WindowFate::SkippedSearching),
            ],
        );
        h.merge(&first);
        h.merge(&first);
        h.merge(&tuner(
            None,
            vec![
                mark(2, WindowFate::Judged(SwitchOutcome::RolledBack)),
                mark(4, WindowFate::SkippedBlend),
                mark(5, WindowFate::Judged(SwitchOutcome::Switched)),
            ],
        ));
        let kinds: Vec<WindowKind> = h.view(1e-3).windows.iter().map(|w| w.kind).collect();
        assert_eq!(
            kinds,
            vec![
                WindowKind::RolledBack,
                WindowKind::Judged,
                WindowKind::Skipped,
                WindowKind::Switched
            ]
        );
    }

    #[test]
    fn the_tuner_line_says_what_the_search_is_doing_and_the_last_decision() {
        let t = tuner(
            Some(7),
            vec![
                mark(5, WindowFate::Judged(SwitchOutcome::Switched)),
                mark(6, WindowFate::SkippedSearching),
            ],
        );
        assert_eq!(
            tuner_line(Some(&t), None).unwrap(),
            "searching window 7: best shadow ISE 1.234e-5 m²s after 480 of 1200 evaluations; \
             8 of 9 windows judged; last: window 5 switched"
        );
        let idle = TunerState {
            searching: None,
            best_shadow_ise_m2s: None,
            recent: Vec::new(),
            ..t
        };
        assert_eq!(
            tuner_line(Some(&idle), None).unwrap(),
            "waiting for a window; 8 of 9 windows judged"
        );
        assert_eq!(tuner_line(None, None), None);
    }
}
