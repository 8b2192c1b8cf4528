//! Time to improvement (issue: how fast the intelligent controller recovers a disturbed loop):
//! from each disturbance (the start of motion, a supply change, a load change) until the real
//! loop's ISE per window comes within [`BAND`] of its settled value after that disturbance,
//! and stays there. Pure: windows in, figures out.
//!
//! Definitions, for windows of one length T:
//! - A disturbance's *segment* runs from it to the next disturbance at a different time (or
//!   the end of the run); disturbances at the same time make one segment. Its windows are
//!   those that start at or after the disturbance and end by the segment's end.
//! - The *settled* ISE is the median of the segment's last half of windows. When the
//!   reference repeats every m windows (m ≥ 2: a triangle of 10 s in windows of 2 s), each
//!   window is compared with the settled value of its own phase (the median of the last
//!   half's windows at that phase), since the ISE of a window depends on where in the
//!   period it lies; the settled figure given is then the mean over the phases.
//! - The *time to improvement* is from the disturbance to the end of the first window from
//!   which every window of the segment lies within ±[`BAND`] of its settled value.
//!
//! A segment of fewer than [`MIN_WINDOWS`] windows (or of fewer than two periods) has no
//! settled value: too short to say.

use teleop_common::schema::{Disturbance, DisturbanceKind};

use super::onset::{STILL_M, STILL_S};
use crate::stats;

/// How close to its settled value a window's ISE must be: ±20 %.
pub const BAND: f64 = 0.2;

/// The fewest windows in a segment for a settled value.
pub const MIN_WINDOWS: usize = 4;

/// The least share of a bin that samples must cover for [`binned_ise`] to keep it.
pub const MIN_COVERAGE: f64 = 0.9;

/// One window of the real loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IseWindow {
    /// Start \[s\].
    pub t0_s: f64,
    /// End \[s\].
    pub t_s: f64,
    /// The real loop's ISE over it [m²·s].
    pub ise_m2s: f64,
}

/// How a segment ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Within the band from `time_s` on.
    Settled,
    /// Even the segment's last window lies outside the band.
    NotSettled,
    /// Too few windows for a settled value.
    TooShort,
}

/// The figures of one disturbance.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovery {
    /// When the disturbance began \[s\].
    pub at_s: f64,
    /// What it was (labels of disturbances at the same time, joined by " + ").
    pub what: String,
    /// End of its segment \[s\].
    pub until_s: f64,
    /// Windows in the segment.
    pub windows: usize,
    /// The settled ISE per window [m²·s] (mean over the phases).
    pub settled_ise_m2s: Option<f64>,
    /// From the disturbance to the end of the first window that stays in the band \[s\].
    pub time_s: Option<f64>,
    /// The same in windows: the number of windows of the segment up to and including it.
    pub windows_to: Option<usize>,
    /// How the segment ended.
    pub verdict: Verdict,
}

impl Recovery {
    /// "4.00 s (2 windows)", "not settled" or "too short".
    pub fn time_text(&self) -> String {
        match (self.verdict, self.time_s, self.windows_to) {
            (Verdict::Settled, Some(t), Some(n)) => {
                format!("{t:.2} s ({n} window{})", if n == 1 { "" } else { "s" })
            }
            (Verdict::TooShort, ..) => "too short".into(),
            _ => "not settled".into(),
        }
    }
}

/// The number of windows per period of a reference repeating every `period_s`, when that is
/// a whole number of windows of `window_s` (1 otherwise: every window compared with one
/// settled value).
pub fn phases(period_s: Option<f64>, window_s: f64) -> usize {
    let Some(p) = period_s else { return 1 };
    if !(p.is_finite() && p > 0.0 && window_s > 0.0) {
        return 1;
    }
    let m = (p / window_s).round();
    if m >= 1.0 && (p / window_s - m).abs() < 1e-6 && m <= 1e6 {
        m as usize
    } else {
        1
    }
}

/// The figures of every disturbance (time order) before `end_s` over `windows` (time order,
/// one length; windows with a non-finite ISE are left out), with `phases` windows per
/// period of the reference (see [`phases`]). The phase of a window is its place in its
/// segment modulo `phases`: it assumes the segment's windows follow one another without a
/// gap, as `tune`'s do (with `phases` 1 a gap changes nothing).
pub fn recoveries(
    windows: &[IseWindow],
    disturbances: &[Disturbance],
    end_s: f64,
    phases: usize,
) -> Vec<Recovery> {
    const EPS_S: f64 = 1e-6;
    let phases = phases.max(1);
    let mut sorted: Vec<&Disturbance> = disturbances.iter().filter(|d| d.at_s < end_s).collect();
    sorted.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    // Group disturbances at one time.
    let mut groups: Vec<(f64, String)> = Vec::new();
    for d in sorted {
        match groups.last_mut() {
            Some((t, what)) if (d.at_s - *t).abs() < EPS_S => {
                what.push_str(" + ");
                what.push_str(&d.label);
            }
            _ => groups.push((d.at_s, d.label.clone())),
        }
    }
    let mut out = Vec::with_capacity(groups.len());
    for (i, (at_s, what)) in groups.iter().enumerate() {
        let until_s = groups.get(i + 1).map_or(end_s, |g| g.0);
        let ise: Vec<&IseWindow> = windows
            .iter()
            .filter(|w| w.ise_m2s.is_finite() && w.t0_s >= at_s - EPS_S && w.t_s <= until_s + EPS_S)
            .collect();
        let n = ise.len();
        let mut r = Recovery {
            at_s: *at_s,
            what: what.clone(),
            until_s,
            windows: n,
            settled_ise_m2s: None,
            time_s: None,
            windows_to: None,
            verdict: Verdict::TooShort,
        };
        if n < MIN_WINDOWS.max(2 * phases) {
            out.push(r);
            continue;
        }
        let last_half = n - n.div_ceil(2);
        let settled: Vec<f64> = (0..phases)
            .map(|p| {
                let mut v: Vec<f64> = (last_half..n)
                    .filter(|j| j % phases == p)
                    .map(|j| ise[j].ise_m2s)
                    .collect();
                stats::sort(&mut v);
                stats::median_of_sorted(&v)
            })
            .collect();
        r.settled_ise_m2s = Some(settled.iter().sum::<f64>() / phases as f64);
        let within = |j: usize| {
            let s = settled[j % phases];
            (ise[j].ise_m2s - s).abs() <= BAND * s
        };
        // The first window from which all lie within the band.
        let first = (0..n).rev().take_while(|&j| within(j)).last();
        match first {
            Some(j) => {
                r.verdict = Verdict::Settled;
                r.time_s = Some(ise[j].t_s - at_s);
                r.windows_to = Some(j + 1);
            }
            None => r.verdict = Verdict::NotSettled,
        }
        out.push(r);
    }
    out
}

/// Where a setpoint starts to move after standing still: the last sample of each still
/// period (the setpoint within ±`still_m` of the period's first value) at least `still_s`
/// long that the setpoint then leaves. `samples` are `(t_s, setpoint_m)` in time order.
pub fn motion_starts(samples: &[(f64, f64)], still_s: f64, still_m: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let Some(&first) = samples.first() else {
        return out;
    };
    let (mut anchor, mut prev_t) = (first, first.0);
    for &(t, sp) in &samples[1..] {
        if (sp - anchor.1).abs() > still_m {
            if prev_t - anchor.0 >= still_s {
                out.push(prev_t);
            }
            anchor = (t, sp);
        }
        prev_t = t;
    }
    out
}

/// A run's disturbances in time order: each start of motion of `setpoints` (`(t_s,
/// setpoint_m)` in time order; [`motion_starts`] with the tuner's [`STILL_S`] and
/// [`STILL_M`], so they are where the tuner's windows restart), and `others` (supply and
/// load changes). With `from_rest` the run's first setpoint ends a rest, as when the loop
/// comes up standing still (a simulated run); a recording has its own rest before the
/// operator moves.
pub fn disturbances(
    setpoints: &[(f64, f64)],
    from_rest: bool,
    others: impl IntoIterator<Item = Disturbance>,
) -> Vec<Disturbance> {
    let starts = match (from_rest, setpoints.first()) {
        (true, Some(&(t0, sp0))) => {
            let mut with_rest = Vec::with_capacity(setpoints.len() + 1);
            with_rest.push((t0 - STILL_S, sp0));
            with_rest.extend_from_slice(setpoints);
            motion_starts(&with_rest, STILL_S, STILL_M)
        }
        _ => motion_starts(setpoints, STILL_S, STILL_M),
    };
    let mut out: Vec<Disturbance> = starts
        .into_iter()
        .map(|at_s| Disturbance {
            at_s,
            kind: DisturbanceKind::MotionStart,
            label: "start of motion".into(),
        })
        .chain(others)
        .collect();
    out.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    out
}

/// ISE per window of `window_s` from a sampled error, in bins aligned at each disturbance
/// (bins `[d, d + T)`, `[d + T, d + 2T)`, ... up to the next disturbance, and from the
/// first sample before the first disturbance): what a recording gives when its windows are
/// not the tuner's. `samples` are `(t_s, error_m)` in time order; each sample's square
/// counts for the time to the next, at most `max_dt_s`. A bin the samples cover for less
/// than [`MIN_COVERAGE`] of its length (a gap: disarmed, a stop) is left out, so that it
/// counts neither as a window nor towards a settled value. No bins when `window_s` would
/// cut the samples' span into more than a million.
pub fn binned_ise(
    samples: &[(f64, f64)],
    disturbances: &[Disturbance],
    window_s: f64,
    max_dt_s: f64,
) -> Vec<IseWindow> {
    let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
        return Vec::new();
    };
    // More than a million windows is not a run's worth: a window far too short.
    if !(window_s.is_finite() && window_s > 0.0 && (last.0 - first.0) / window_s <= 1e6) {
        return Vec::new();
    }
    let mut starts: Vec<f64> = disturbances
        .iter()
        .map(|d| d.at_s)
        .filter(|t| *t > first.0 && *t < last.0)
        .collect();
    starts.insert(0, first.0);
    starts.sort_by(f64::total_cmp);
    starts.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
    let mut bins = Vec::new();
    for (i, &s) in starts.iter().enumerate() {
        let end = starts.get(i + 1).copied().unwrap_or(last.0);
        let mut k = 0u32;
        loop {
            // From the segment's start by multiples, so that no sum drifts or stalls.
            let t0 = s + f64::from(k) * window_s;
            let t1 = t0 + window_s;
            if !(t1 <= end + 1e-9 && t1 > t0) {
                break;
            }
            bins.push((
                IseWindow {
                    t0_s: t0,
                    t_s: t1,
                    ise_m2s: 0.0,
                },
                0.0f64,
            ));
            k += 1;
        }
    }
    let mut b = 0usize;
    for pair in samples.windows(2) {
        let ((t, e), (t_next, _)) = (pair[0], pair[1]);
        while b < bins.len() && bins[b].0.t_s <= t {
            b += 1;
        }
        let Some((bin, covered_s)) = bins.get_mut(b) else {
            break;
        };
        if t >= bin.t0_s {
            let dt = (t_next.min(bin.t_s) - t).min(max_dt_s);
            bin.ise_m2s += e * e * dt;
            *covered_s += dt;
        }
    }
    bins.into_iter()
        .filter(|(_, covered_s)| *covered_s >= MIN_COVERAGE * window_s)
        .map(|(bin, _)| bin)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::schema::DisturbanceKind;

    fn d(at_s: f64, label: &str) -> Disturbance {
        Disturbance {
            at_s,
            kind: DisturbanceKind::Supply,
            label: label.into(),
        }
    }

    fn windows(ise: &[f64], t0: f64, len: f64) -> Vec<IseWindow> {
        ise.iter()
            .enumerate()
            .map(|(i, &v)| IseWindow {
                t0_s: t0 + i as f64 * len,
                t_s: t0 + (i + 1) as f64 * len,
                ise_m2s: v,
            })
            .collect()
    }

    #[test]
    fn a_loop_that_recovers_in_two_windows_is_timed_from_the_disturbance() {
        // Before: 1.0 settled. At 10 s the ISE jumps to 5, falls to 2.1 and settles at 2.
        let mut ise = vec![3.0, 1.0, 1.0, 1.0, 1.0];
        ise.extend([5.0, 2.1, 2.0, 1.9, 2.0, 2.0, 2.0, 2.1, 2.0, 2.0]);
        let w = windows(&ise, 0.0, 2.0);
        let r = recoveries(&w, &[d(0.0, "start"), d(10.0, "drop")], 30.0, 1);
        assert_eq!(r.len(), 2);
        assert_eq!(r[0].windows, 5);
        assert_eq!(r[0].settled_ise_m2s, Some(1.0));
        assert_eq!(r[0].time_s, Some(4.0));
        assert_eq!(r[0].windows_to, Some(2));
        assert_eq!(r[1].windows, 10);
        assert_eq!(r[1].settled_ise_m2s, Some(2.0));
        assert_eq!(r[1].verdict, Verdict::Settled);
        assert_eq!(r[1].windows_to, Some(2));
        assert!((r[1].time_s.unwrap() - 4.0).abs() < 1e-12);
        assert_eq!(r[1].time_text(), "4.00 s (2 windows)");
    }

    #[test]
    fn a_late_excursion_restarts_the_count_and_a_last_one_means_not_settled() {
        let w = windows(&[5.0, 1.0, 1.0, 3.0, 1.0, 1.0, 1.0, 1.0], 0.0, 1.0);
        let r = recoveries(&w, &[d(0.0, "start")], 8.0, 1);
        assert_eq!(r[0].windows_to, Some(5));
        let w = windows(&[1.0, 1.0, 1.0, 1.0, 1.0, 3.0], 0.0, 1.0);
        let r = recoveries(&w, &[d(0.0, "start")], 6.0, 1);
        assert_eq!(r[0].verdict, Verdict::NotSettled);
        assert_eq!(r[0].time_text(), "not settled");
    }

    #[test]
    fn periodic_windows_are_compared_phase_by_phase() {
        // A period of 3 windows whose ISE is 1, 4, 1: against one settled value (1) only
        // the last window lies in the band; phase by phase the loop is settled from the start.
        let cycle = [1.0, 4.0, 1.0];
        let ise: Vec<f64> = cycle.iter().cycle().take(12).copied().collect();
        let w = windows(&ise, 0.0, 2.0);
        let one = recoveries(&w, &[d(0.0, "start")], 24.0, 1);
        assert_eq!(one[0].windows_to, Some(12));
        let by_phase = recoveries(&w, &[d(0.0, "start")], 24.0, 3);
        assert_eq!(by_phase[0].windows_to, Some(1));
        assert_eq!(by_phase[0].settled_ise_m2s, Some(2.0));
        assert_eq!(phases(Some(10.0), 2.0), 5);
        assert_eq!(phases(Some(2.0), 2.0), 1);
        assert_eq!(phases(Some(3.0), 2.0), 1);
        assert_eq!(phases(None, 2.0), 1);
    }

    #[test]
    fn disturbances_at_one_time_make_one_segment_and_short_segments_are_said() {
        let w = windows(&[1.0; 10], 0.0, 1.0);
        let r = recoveries(&w, &[d(0.0, "a"), d(0.0, "b"), d(8.0, "c")], 10.0, 1);
        assert_eq!(r.len(), 2);
        assert_eq!(r[0].what, "a + b");
        assert_eq!(r[0].windows, 8);
        assert_eq!(r[1].verdict, Verdict::TooShort);
        assert_eq!(r[1].time_text(), "too short");
    }

    #[test]
    fn binned_ise_integrates_the_error_in_bins_aligned_at_each_disturbance() {
        // 1 ms samples of a constant 0.01 m error from 0 to 10 s; a disturbance at 3.5 s.
        let samples: Vec<(f64, f64)> = (0..=10_000).map(|k| (k as f64 * 1e-3, 0.01)).collect();
        let bins = binned_ise(&samples, &[d(3.5, "x")], 2.0, 0.01);
        let starts: Vec<f64> = bins.iter().map(|b| b.t0_s).collect();
        assert_eq!(starts.len(), 4, "{starts:?}");
        for (s, want) in starts.iter().zip([0.0, 3.5, 5.5, 7.5]) {
            assert!((s - want).abs() < 1e-9, "{starts:?}");
        }
        for b in &bins {
            assert!((b.ise_m2s - 2.0 * 1e-4).abs() < 1e-9, "{b:?}");
        }
        assert!(binned_ise(&[], &[], 2.0, 0.01).is_empty());
        // A gap of 1.5 s in 1 ms samples: the bins it covers are left out, not counted as
        // windows of no error.
        let gap: Vec<(f64, f64)> = (0..=6000)
            .map(|k| k as f64 * 1e-3)
            .filter(|t| !(2.5..4.0).contains(t))
            .map(|t| (t, 0.01))
            .collect();
        let bins = binned_ise(&gap, &[], 2.0, 0.01);
        let starts: Vec<f64> = bins.iter().map(|b| b.t0_s).collect();
        assert_eq!(starts, vec![0.0, 4.0], "{bins:?}");
        // A window far too short for the run gives no bins (not a loop without end).
        assert!(binned_ise(&samples, &[], 1e-300, 0.01).is_empty());
    }

    #[test]
    fn motion_starts_after_a_still_period_not_at_a_sine_peak() {
        // Still at 0.5 m for 1.5 s, a 0.5 Hz sine of 80 mm from 1.5 s to 10 s.
        let samples: Vec<(f64, f64)> = (0..10_000)
            .map(|k| {
                let t = k as f64 * 1e-3;
                let sp = if t < 1.5 {
                    0.5
                } else {
                    0.5 + 0.08 * (std::f64::consts::PI * (t - 1.5)).sin()
                };
                (t, sp)
            })
            .collect();
        let starts = motion_starts(&samples, 0.5, 1e-4);
        assert_eq!(starts.len(), 1, "{starts:?}");
        assert!((starts[0] - 1.5).abs() < 0.01, "{starts:?}");
        assert!(motion_starts(&samples[..1000], 0.5, 1e-4).is_empty());
    }
}
