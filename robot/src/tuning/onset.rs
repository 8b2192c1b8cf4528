//! Where the tuner's windows begin and end around a start of motion. Pure: one reference
//! sample in per tick, a decision out.
//!
//! Windows are `window_ticks` long, with one exception. When the reference starts to move
//! after standing still (within [`STILL_M`] of where it came to rest for at least
//! [`STILL_S`], or from the start of the run, when the loop has just come up at rest), the
//! window restarts at that tick, and this first window of motion is `onset_ticks` long. What
//! the window held before is dropped: mostly the rest, which says nothing about the gains.
//! The short first window lets the first better gains reach the loop inside the first window
//! of motion, instead of at its end, when the lag that the starting gains build up over a
//! whole window would still have to decay in the next one.
//!
//! A start of motion here is the one the time to improvement counts from
//! ([`super::improvement::motion_starts`] with the same [`STILL_S`] and [`STILL_M`]).

/// How long the reference must stand still before a move counts as a start of motion \[s\]
/// (a ramp slower than [`STILL_M`] per [`STILL_S`], about 0.3 mm/s, reads as standing still
/// and starting again).
pub const STILL_S: f64 = 0.3;

/// How far the reference may wander while standing still \[m\].
pub const STILL_M: f64 = 1e-4;

/// What a tick does to the window being recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cut {
    /// Nothing: the tick joins the window.
    Continue,
    /// Motion starts at this tick: the window restarts here (what it holds is dropped) and
    /// is [`WindowPlan::onset_ticks`] long.
    Restart,
}

/// The window plan: window lengths and the start-of-motion restart.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowPlan {
    window_ticks: usize,
    onset_ticks: usize,
    /// Ticks of rest that make the next move a start of motion.
    still_ticks: usize,
    /// Where the reference came to rest, and for how many ticks it has stayed there.
    rest: Option<(f64, usize)>,
    /// The length of the window being recorded.
    current_ticks: usize,
}

impl WindowPlan {
    /// Windows of `window_ticks` (≥ 2) ticks of `dt_s`, the first of motion `onset_ticks`
    /// long; an `onset_ticks` of 0, or of at least `window_ticks`, keeps every window whole.
    pub fn new(window_ticks: usize, onset_ticks: usize, dt_s: f64) -> Self {
        let window_ticks = window_ticks.max(2);
        let onset_ticks = if onset_ticks == 0 || onset_ticks >= window_ticks {
            window_ticks
        } else {
            onset_ticks.max(2)
        };
        let still_ticks = if dt_s.is_finite() && dt_s > 0.0 {
            ((STILL_S / dt_s).round() as usize).max(1)
        } else {
            1
        };
        Self {
            window_ticks,
            onset_ticks,
            still_ticks,
            rest: None,
            current_ticks: window_ticks,
        }
    }

    /// The length of an ordinary window \[ticks\].
    pub fn window_ticks(&self) -> usize {
        self.window_ticks
    }

    /// The length of the first window of motion \[ticks\].
    pub fn onset_ticks(&self) -> usize {
        self.onset_ticks
    }

    /// The length of the window being recorded \[ticks\]: it ends when it holds this many.
    pub fn current_ticks(&self) -> usize {
        self.current_ticks
    }

    /// Called when a window has ended: the next is an ordinary one.
    pub fn window_ended(&mut self) {
        self.current_ticks = self.window_ticks;
    }

    /// One tick's reference \[m\], before the tick joins the window.
    pub fn push(&mut self, ref_m: f64) -> Cut {
        if !ref_m.is_finite() {
            // No reference: neither still nor a start of motion.
            self.rest = None;
            return Cut::Continue;
        }
        let Some((anchor_m, still_ticks)) = self.rest else {
            // The run's first reference: the loop has just come up, at rest. Counted as a
            // whole rest, so that motion from the first ticks is a start of motion.
            self.rest = Some((ref_m, self.still_ticks));
            return Cut::Continue;
        };
        if (ref_m - anchor_m).abs() <= STILL_M {
            self.rest = Some((anchor_m, still_ticks.saturating_add(1)));
            return Cut::Continue;
        }
        // The reference has left its rest: a new rest may begin here.
        self.rest = Some((ref_m, 0));
        if still_ticks >= self.still_ticks && self.onset_ticks < self.window_ticks {
            self.current_ticks = self.onset_ticks;
            Cut::Restart
        } else {
            Cut::Continue
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feeds `refs`, returning the ticks that restart a window.
    fn restarts(plan: &mut WindowPlan, refs: impl IntoIterator<Item = f64>) -> Vec<usize> {
        refs.into_iter()
            .enumerate()
            .filter(|(_, r)| plan.push(*r) == Cut::Restart)
            .map(|(k, _)| k)
            .collect()
    }

    #[test]
    fn motion_from_the_first_ticks_is_a_start_of_motion() {
        let mut p = WindowPlan::new(2000, 1000, 1e-3);
        // A ramp of 0.04 mm per tick from the first tick: past the 0.1 mm band at tick 3.
        let got = restarts(&mut p, (0..100).map(|k| 0.5 + f64::from(k) * 0.04e-3));
        assert_eq!(got, vec![3]);
        assert_eq!(p.current_ticks(), 1000);
        p.window_ended();
        assert_eq!(p.current_ticks(), 2000);
    }

    #[test]
    fn a_rest_shorter_than_still_s_is_not_a_new_start() {
        let mut p = WindowPlan::new(2000, 1000, 1e-3);
        // Steps of 1 mm: every moving tick leaves the band.
        let ramp = |from: f64| (1..10).map(move |k| from + f64::from(k) * 1e-3);
        let mut refs = vec![0.5];
        refs.extend(ramp(0.5)); // moving from the start
        refs.extend(std::iter::repeat_n(0.509, 299)); // still for 0.299 s: short of STILL_S
        refs.extend(ramp(0.509)); // moves again
        refs.extend(std::iter::repeat_n(0.518, 300)); // still for STILL_S
        let second_start = refs.len();
        refs.extend(ramp(0.518));
        let got = restarts(&mut p, refs);
        // The run's start (tick 1), none after the short rest, one after the whole one (the
        // rest began at the ramp's last tick, at 0.518, just before).
        assert_eq!(got, vec![1, second_start], "{got:?}");
    }

    #[test]
    fn noise_within_the_band_keeps_the_rest() {
        let mut p = WindowPlan::new(100, 50, 1e-3);
        let refs = (0..1000).map(|k| 0.3 + 0.09e-3 * if k % 2 == 0 { 1.0 } else { -0.0 });
        assert!(restarts(&mut p, refs).is_empty());
    }

    #[test]
    fn an_onset_of_zero_or_a_whole_window_never_restarts() {
        for onset in [0, 100, 500] {
            let mut p = WindowPlan::new(100, onset, 1e-3);
            assert_eq!(p.onset_ticks(), 100);
            let got = restarts(&mut p, (0..300).map(|k| f64::from(k) * 1e-3));
            assert!(got.is_empty(), "{onset}: {got:?}");
            assert_eq!(p.current_ticks(), 100);
        }
    }

    #[test]
    fn a_missing_reference_is_neither_rest_nor_motion() {
        let mut p = WindowPlan::new(100, 50, 1e-3);
        let mut refs = vec![f64::NAN; 10];
        refs.extend((0..50).map(|k| f64::from(k) * 1e-3));
        // The first finite reference (tick 10) is the run's start, at rest.
        assert_eq!(restarts(&mut p, refs), vec![11]);
    }

    /// The plan's starts of motion are the time to improvement's, on the same reference.
    #[test]
    fn the_starts_are_those_the_time_to_improvement_counts_from() {
        let dt = 1e-3;
        let mut refs = Vec::new();
        // Still 1 s, a 2 s sine, still 0.5 s, a ramp, still 0.2 s (too short), a ramp.
        refs.extend(std::iter::repeat_n(0.5, 1000));
        refs.extend(
            (0..2000).map(|k| 0.5 + 0.05 * (std::f64::consts::PI * f64::from(k) * dt).sin()),
        );
        let last = *refs.last().unwrap_or(&0.5);
        refs.extend(std::iter::repeat_n(last, 500));
        refs.extend((1..500).map(|k| last + f64::from(k) * 1e-4));
        let last = *refs.last().unwrap_or(&0.5);
        refs.extend(std::iter::repeat_n(last, 200));
        refs.extend((1..500).map(|k| last - f64::from(k) * 1e-4));
        let samples: Vec<(f64, f64)> = refs
            .iter()
            .enumerate()
            .map(|(k, r)| (k as f64 * dt, *r))
            .collect();
        let counted = super::super::improvement::motion_starts(&samples, STILL_S, STILL_M);
        let mut p = WindowPlan::new(2000, 1000, dt);
        let got = restarts(&mut p, refs);
        // motion_starts gives the last still sample, the plan restarts on the next.
        let got_s: Vec<f64> = got.iter().map(|k| (*k - 1) as f64 * dt).collect();
        assert_eq!(got_s.len(), counted.len(), "{got_s:?} {counted:?}");
        for (a, b) in got_s.iter().zip(&counted) {
            assert!((a - b).abs() < 1e-9, "{got_s:?} {counted:?}");
        }
        assert_eq!(got.len(), 2);
    }
}
