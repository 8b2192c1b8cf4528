//! The report's text summary: inputs, tracking and force, the switch list (like the paper's
//! Table 3), latency percentiles, safety events and stops. Pure: formats a [`ReportData`].

use std::fmt::Write;

use teleop_common::msg::{LinkReport, LinkState, SwitchOutcome};
use teleop_common::schema::LedgerEntry;

use super::data::{ReportData, armed_tracking, is_change, percentile, recoveries};

fn g3(g: [f64; 3]) -> String {
    format!("{:>7.1} {:>7.2} {:>6.3}", g[0], g[1], g[2])
}

fn opt(v: Option<f64>, scale: f64, prec: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{:.*}", prec, x * scale),
        _ => "-".into(),
    }
}

fn link_line(name: &str, l: &LinkReport) -> String {
    format!(
        "  {name:<9} {:?}; RTT p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs; loss {:.3} % ({} lost of {}); decode errors {}; loop overruns {}, lateness p99 {:.0} µs, max {:.0} µs",
        l.state,
        l.rtt_p50_us,
        l.rtt_p99_us,
        l.rtt_p999_us,
        l.loss_frac * 100.0,
        l.lost,
        l.received + l.lost,
        l.decode_errors,
        l.loop_overruns,
        l.loop_late_p99_us,
        l.loop_late_max_us,
    )
}

/// The text summary: inputs, tracking and force, the switch list (like the paper's Table 3),
/// latency percentiles, safety events and stops.
pub fn summary(d: &ReportData) -> String {
    let mut o = String::new();
    recordings(&mut o, d);
    tracking_and_force(&mut o, d);
    switch(&mut o, d);
    time_to_improvement(&mut o, d);
    latency(&mut o, d);
    safety(&mut o, d);
    events(&mut o, d);
    o
}

/// The run's inputs: each recording, the clock alignment and the reader's notes.
fn recordings(o: &mut String, d: &ReportData) {
    let _ = writeln!(o, "# Teleoperation run report\n");
    let _ = writeln!(o, "## Recordings");
    for (name, src) in [("robot", &d.robot), ("operator", &d.operator)] {
        match src {
            Some(s) => {
                let _ = writeln!(
                    o,
                    "  {name:<9} {} — {} messages over {:.1} s{}{}{}",
                    s.path.display(),
                    s.messages,
                    s.last_s,
                    if s.truncated {
                        "; CUT OFF (no footer)"
                    } else {
                        ""
                    },
                    if s.skipped > 0 {
                        format!("; {} skipped by the reader", s.skipped)
                    } else {
                        String::new()
                    },
                    if s.unreadable > 0 {
                        format!("; {} not understood by the report", s.unreadable)
                    } else {
                        String::new()
                    },
                );
            }
            None => {
                let _ = writeln!(o, "  {name:<9} (none given)");
            }
        }
    }
    if let Some(off) = d.operator_offset_s {
        let _ = writeln!(
            o,
            "  time axis: robot clock; operator clock aligned through received states (operator − robot = {off:.3} s)"
        );
    }
    for n in &d.notes {
        let _ = writeln!(o, "  note: {n}");
    }
}

/// Tracking while armed and the largest forces.
fn tracking_and_force(o: &mut String, d: &ReportData) {
    let _ = writeln!(o, "\n## Tracking and force");
    let (n, rms, max) = armed_tracking(&d.states);
    if n > 0 {
        let _ = writeln!(
            o,
            "  servo while armed: {n} states, setpoint − position RMS {:.2} mm, max {:.2} mm",
            rms * 1e3,
            max * 1e3
        );
    } else {
        let _ = writeln!(o, "  the robot was never armed in the recording");
    }
    let fmax = d.states.iter().map(|p| p.force_n).fold(0.0f64, f64::max);
    let _ = writeln!(o, "  largest sensed contact force {fmax:.1} N");
    if !d.hand.is_empty() {
        let hmax = d.hand.iter().map(|h| h.hand_n.abs()).fold(0.0f64, f64::max);
        let _ = writeln!(o, "  largest force in the hand {hmax:.2} N");
    }
}

/// The switch's decisions: counts, the tuner's windows and searches, and every change of gains.
fn switch(o: &mut String, d: &ReportData) {
    let _ = writeln!(o, "\n## Intelligent switch (cf. the paper's Table 3)");
    let count = |k: SwitchOutcome| d.decisions.iter().filter(|x| x.outcome == k).count();
    let evals: u64 = d.tuning.last().map_or(0, |t| t.1.evaluations);
    let _ = writeln!(
        o,
        "  {} windows judged: {} switched, {} rolled back, {} kept, {} rejected; {} shadow evaluations in the last search",
        d.decisions.len(),
        count(SwitchOutcome::Switched),
        count(SwitchOutcome::RolledBack),
        count(SwitchOutcome::Kept),
        count(SwitchOutcome::Rejected),
        evals
    );
    if let Some(c) = window_counts(d) {
        let _ = writeln!(o, "  tuner windows: {}", c.line());
    }
    if !d.tuning.is_empty() {
        let rejected: u64 = d.tuning.iter().map(|t| t.1.rejected).sum();
        let evaluated: u64 = d.tuning.iter().map(|t| t.1.evaluations).sum();
        let _ = writeln!(
            o,
            "  filtration: {rejected} of {evaluated} shadow evaluations rejected as unsafe over {} searches",
            d.tuning.len()
        );
    }
    switch_changes(o, d);
    if !d.tuning.is_empty() {
        let first = d.tuning.first().map(|t| t.1.real_ise_m2s * 1e6);
        let last = d.tuning.last().map(|t| t.1.real_ise_m2s * 1e6);
        let _ = writeln!(
            o,
            "  rig ISE per window: first {} mm²·s, last {} mm²·s",
            opt(first, 1.0, 2),
            opt(last, 1.0, 2)
        );
    }
}

/// Every change of gains, one line and its reason each (like the paper's Table 3).
fn switch_changes(o: &mut String, d: &ReportData) {
    let changes: Vec<&LedgerEntry> = d
        .decisions
        .iter()
        .filter(|x| is_change(x.outcome))
        .collect();
    if changes.is_empty() {
        let _ = writeln!(o, "  no switch: the gains stayed as they started");
    } else {
        let _ = writeln!(
            o,
            "  {:>6} {:>8}  {:<10} {:>23} -> {:>23}  {:>11} {:>11}",
            "window",
            "t [s]",
            "outcome",
            "from K1, K2, K3",
            "to K1, K2, K3",
            "rig ISE",
            "shadow ISE"
        );
        let _ = writeln!(o, "  {:>88}", "[mm²·s]     [mm²·s]");
        for x in changes {
            let _ = writeln!(
                o,
                "  {:>6} {:>8.2}  {:<10} {} -> {}  {:>11} {:>11}",
                x.window,
                x.t_s,
                format!("{:?}", x.outcome),
                g3(x.from.to_array()),
                g3(x.to.to_array()),
                opt(Some(x.real_ise_m2s), 1e6, 2),
                opt(x.shadow_ise_m2s, 1e6, 2)
            );
            let _ = writeln!(o, "  {:>6} {:>8}  {}", "", "", x.reason);
        }
    }
}

/// The time to improvement after each disturbance, when the recording has one.
fn time_to_improvement(o: &mut String, d: &ReportData) {
    if let Some(r) = recoveries(d) {
        let _ = writeln!(o, "\n## Time to improvement");
        let _ = writeln!(
            o,
            "  rig ISE per {} s window (windows from each disturbance, while armed) within ±{:.0} % \
             of its settled value (median of the segment's last half), and staying there",
            r.window_s,
            100.0 * crate::tuning::improvement::BAND
        );
        let _ = writeln!(
            o,
            "  {:>8}  {:>22} {:>8} {:>14}  disturbance",
            "at [s]", "time", "windows", "settled ISE"
        );
        let _ = writeln!(o, "  {:>56}", "[mm²·s]");
        for x in &r.recoveries {
            let _ = writeln!(
                o,
                "  {:>8.2}  {:>22} {:>8} {:>14}  {}",
                x.at_s,
                x.time_text(),
                x.windows,
                opt(x.settled_ise_m2s, 1e6, 3),
                x.what
            );
        }
        let _ = writeln!(
            o,
            "  (the same figures with the linear gains throughout: `teleop-robot tune` on the \
             scenario prints both)"
        );
    }
}

/// Round-trip percentiles and each side's link report.
fn latency(o: &mut String, d: &ReportData) {
    let _ = writeln!(o, "\n## Latency");
    if !d.rtt_us.is_empty() {
        let mut v = d.rtt_us.clone();
        crate::stats::sort(&mut v);
        let p = |q| opt(percentile(&v, q), 1.0, 0);
        let _ = writeln!(
            o,
            "  round trip of {} robot states (operator-side, hold time removed): p50 {} µs, p90 {} µs, p99 {} µs, p99.9 {} µs, max {} µs",
            v.len(),
            p(0.5),
            p(0.9),
            p(0.99),
            p(0.999),
            opt(v.last().copied(), 1.0, 0)
        );
    }
    for (name, links) in [("robot", &d.robot_link), ("operator", &d.operator_link)] {
        if let Some(l) = links.last() {
            let _ = writeln!(o, "{}", link_line(name, &l.report));
        }
        let degraded = links
            .windows(2)
            .filter(|w| w[0].report.state != w[1].report.state)
            .count();
        if !links.is_empty() {
            let lost_s: f64 = links
                .windows(2)
                .filter(|w| w[0].report.state == LinkState::Lost)
                .map(|w| w[1].t_s - w[0].t_s)
                .sum();
            let _ = writeln!(
                o,
                "  {:<9} {} link-state changes, {:.2} s Lost",
                "", degraded, lost_s
            );
        }
    }
}

/// Safety transitions and stops.
fn safety(o: &mut String, d: &ReportData) {
    let _ = writeln!(o, "\n## Safety");
    if d.safety.is_empty() {
        let _ = writeln!(o, "  no safety transition recorded");
    }
    for x in &d.safety {
        let _ = writeln!(
            o,
            "  {:>8.3} s  {:?} -> {:?} ({:?}){}{}",
            x.t_s,
            x.from,
            x.to,
            x.reason,
            Some(x.x_m)
                .filter(|v| v.is_finite())
                .map_or(String::new(), |v| format!(" at {:.1} mm", v * 1e3)),
            x.command_age_ms
                .map_or(String::new(), |v| format!(", newest command {v:.1} ms old"))
        );
    }
    for x in &d.stops {
        let _ = writeln!(
            o,
            "  stop at {:.3} s: detected with the newest command {} ms old, standstill after {} ms, {} mm past the hold point",
            x.t_stop_s,
            opt(Some(x.command_age_ms), 1.0, 1),
            opt(Some(x.standstill_ms), 1.0, 0),
            opt(Some(x.past_hold_m), 1e3, 2)
        );
    }
}

/// The first 40 events.
fn events(o: &mut String, d: &ReportData) {
    if !d.events.is_empty() {
        let _ = writeln!(o, "\n## Events");
        let shown = 40;
        for (t, who, text) in d.events.iter().take(shown) {
            let _ = writeln!(o, "  {t:>8.3} s  {who:<8} {text}");
        }
        if d.events.len() > shown {
            let _ = writeln!(o, "  … {} more", d.events.len() - shown);
        }
    }
}

/// The tuner's windows in the recording: judged (one trace each, moving when its recorded
/// reference spans [`teleop_common::schema::MOVING_SPAN_M`]) and skipped by reason; `None`
/// when the recording has neither (no tuner).
pub fn window_counts(d: &ReportData) -> Option<teleop_common::schema::WindowCounts> {
    if d.windows.is_empty() && d.skipped.is_empty() {
        return None;
    }
    let mut c = teleop_common::schema::WindowCounts {
        restarted: d.restarted,
        ..Default::default()
    };
    for w in &d.windows {
        c.judge(teleop_common::schema::moving(&w.ref_m));
    }
    for w in &d.skipped {
        c.skip(w);
    }
    Some(c)
}
