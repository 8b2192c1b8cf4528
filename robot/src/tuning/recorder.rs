//! The window being recorded from the loop's samples, and the restart rule: a window
//! restarts at the tick where the reference starts to move after a rest ([`WindowPlan`]: that
//! first window of motion is shorter) and at the tick where the gains change, so each window
//! holds one gain set. [`super::core::TunerCore`] owns one.

use teleop_common::schema::{WindowRestarted, moving};

use super::onset::{Cut, WindowPlan};
use super::sample::LoopSample;
use super::window::WindowData;
use crate::control::{Gains, Pid};
use crate::hydraulics::{CommandPath, HydraulicState};

/// A finished window of the real loop.
#[derive(Debug, Clone)]
pub(super) struct Finished {
    /// Its data.
    pub(super) window: WindowData,
    /// The real loop's ISE over it \[m²·s\].
    pub(super) real_ise_m2s: f64,
    /// The servo tracked throughout.
    pub(super) tracking: bool,
    /// The gains on every one of its ticks (a change restarts the window).
    pub(super) gains: Gains,
    /// The measured positions \[m\].
    pub(super) real_m: Vec<f64>,
    /// The end of its last tick \[s\].
    pub(super) t_end_s: f64,
    /// Its reference moved.
    pub(super) moving: bool,
}

/// Where a window starts: its first tick's time, the observer's estimate, the controller's
/// and the command path's state.
#[derive(Debug, Clone)]
struct WindowStart {
    t0_s: f64,
    initial: HydraulicState,
    pid: Pid,
    drive: CommandPath,
}

/// The window being recorded, and the restart rule.
#[derive(Debug, Clone)]
pub(super) struct WindowRecorder {
    start: Option<WindowStart>,
    refs: Vec<f64>,
    xs: Vec<f64>,
    ps: Vec<f64>,
    fext: Vec<f64>,
    ise_m2s: f64,
    all_tracking: bool,
    /// The gains of the window's ticks (None before its first).
    gains: Option<Gains>,
    index: u64,
    /// Partial windows dropped, not yet taken.
    pub(super) dropped: Vec<WindowRestarted>,
    /// Window lengths, and the restart at a start of motion.
    plan: WindowPlan,
}

impl WindowRecorder {
    /// Windows of `n` ticks of `dt_s`, the first after a start of motion `onset_ticks` long.
    pub(super) fn new(n: usize, onset_ticks: usize, dt_s: f64) -> Self {
        Self {
            start: None,
            refs: Vec::with_capacity(n),
            xs: Vec::with_capacity(n),
            ps: Vec::with_capacity(n),
            fext: Vec::with_capacity(n),
            ise_m2s: 0.0,
            all_tracking: true,
            gains: None,
            index: 0,
            dropped: Vec::new(),
            plan: WindowPlan::new(n, onset_ticks, dt_s),
        }
    }

    /// Drops what the window holds so far, reported as a restart when it held more than a
    /// tick: it starts again with the tick at `t_s`.
    pub(super) fn drop_partial(&mut self, t_s: f64) {
        if self.refs.len() > 1
            && let Some(s) = &self.start
        {
            self.dropped.push(WindowRestarted {
                window: self.index,
                t0_s: s.t0_s,
                t_s,
            });
        }
        self.start = None;
        self.refs.clear();
        self.xs.clear();
        self.ps.clear();
        self.fext.clear();
        self.ise_m2s = 0.0;
        self.all_tracking = true;
    }

    /// One tick; the window, when this tick ended it.
    pub(super) fn push(&mut self, s: &LoopSample, dt_s: f64) -> Option<Finished> {
        if self.plan.push(s.ref_m) == Cut::Restart && self.start.is_some() {
            // Motion starts: the window restarts here, shorter ([`WindowPlan`]); what it held
            // (mostly the rest before) is dropped.
            self.drop_partial(s.t_s);
        }
        if self.start.is_some() && self.gains != Some(s.gains) {
            // The gains changed: what the window holds says nothing about one gain set, so it
            // restarts here; after a blend it starts on the first tick with the new gains.
            self.drop_partial(s.t_s);
        }
        if self.start.is_none() {
            self.gains = Some(s.gains);
            self.start = Some(WindowStart {
                t0_s: s.t_s,
                initial: s.estimate,
                pid: s.pid,
                drive: s.drive,
            });
        }
        let e = s.ref_m - s.meas.x_m;
        self.ise_m2s += e * e * dt_s;
        self.all_tracking &= s.tracking;
        self.refs.push(s.ref_m);
        self.xs.push(s.meas.x_m);
        self.ps.push(s.meas.ps_pa);
        self.fext.push(s.meas.force_n);
        if self.refs.len() < self.plan.current_ticks() {
            return None;
        }
        self.plan.window_ended();
        let n = self.plan.window_ticks();
        let start = self.start.take()?;
        let gains = self.gains?;
        let window = WindowData {
            index: self.index,
            t0_s: start.t0_s,
            initial: start.initial,
            pid: start.pid,
            drive: start.drive,
            reference_m: std::mem::replace(&mut self.refs, Vec::with_capacity(n)),
            ps_pa: std::mem::replace(&mut self.ps, Vec::with_capacity(n)),
            fext_n: std::mem::replace(&mut self.fext, Vec::with_capacity(n)),
        };
        self.index += 1;
        let out = Finished {
            moving: moving(&window.reference_m),
            window,
            real_ise_m2s: std::mem::take(&mut self.ise_m2s),
            tracking: std::mem::replace(&mut self.all_tracking, true),
            gains,
            real_m: std::mem::replace(&mut self.xs, Vec::with_capacity(n)),
            t_end_s: s.t_s + dt_s,
        };
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tuning::sample::test_sample;

    const DT: f64 = 1e-3;

    #[test]
    fn a_window_restarts_where_the_gains_change_and_holds_one_gain_set() {
        let n = 100;
        let mut rec = WindowRecorder::new(n, 0, DT);
        let (a, b) = (
            Gains::from_array([33.0, 0.3, 0.03]),
            Gains::from_array([100.0, 1.0, 0.1]),
        );
        let mut finished = Vec::new();
        // 60 ticks of A, a 20-tick blend (the gains change every tick), then B.
        for k in 0..300 {
            let g = match k {
                0..60 => a,
                60..80 => Gains::from_array([33.0 + k as f64, 0.3, 0.03]),
                _ => b,
            };
            if let Some(f) = rec.push(&test_sample(k, g), DT) {
                finished.push(f);
            }
        }
        // The partial window of A is dropped and reported once (the blend's one-tick
        // windows are not reported); the windows after hold B throughout, the first
        // starting on B's first tick.
        assert_eq!(rec.dropped.len(), 1);
        assert_eq!(rec.dropped[0].window, 0);
        assert_eq!(finished.len(), 2);
        for f in &finished {
            assert_eq!(f.gains, b);
            assert_eq!(f.window.reference_m.len(), n);
        }
        assert!((finished[0].window.t0_s - 0.080).abs() < 1e-12);
        assert_eq!(finished[0].window.index, 0);
        assert_eq!(finished[1].window.index, 1);
        // A window ends at the end of its last tick.
        assert!((finished[0].t_end_s - 0.180).abs() < 1e-12);
    }

    #[test]
    fn the_first_window_of_motion_starts_with_it_and_is_shorter() {
        let mut rec = WindowRecorder::new(100, 40, DT);
        let g = Gains::from_array([33.0, 0.3, 0.03]);
        let mut finished = Vec::new();
        // Still at 0.5 m for 150 ticks, then 2 mm per tick: past the 0.1 mm band at tick 151.
        for k in 0..400 {
            let mut s = test_sample(k, g);
            s.ref_m = 0.5 + 2e-3 * k.saturating_sub(150) as f64;
            if let Some(f) = rec.push(&s, DT) {
                finished.push(f);
            }
        }
        let lens: Vec<usize> = finished.iter().map(|f| f.window.len()).collect();
        // A still window, then the 51 still ticks since are dropped at the start of motion
        // (reported as a restart); the first window of motion (40 ticks from tick 151),
        // then whole ones.
        assert_eq!(lens, vec![100, 40, 100, 100], "{lens:?}");
        assert!(!finished[0].moving);
        assert!((finished[1].window.t0_s - 0.151).abs() < 1e-12);
        assert!(finished[1..].iter().all(|f| f.moving && f.gains == g));
        assert_eq!(rec.dropped.len(), 1);
        assert!((rec.dropped[0].t0_s - 0.100).abs() < 1e-12);
        assert!((rec.dropped[0].t_s - 0.151).abs() < 1e-12);
    }
}
