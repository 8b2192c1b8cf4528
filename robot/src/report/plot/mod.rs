//! The report's PNG plots (plotters, bitmap backend; text with the embedded DejaVu Sans, so
//! no system font library is needed).

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use teleop_common::msg::{LinkState, SafetyState, SwitchOutcome};

use super::data::{ReportData, ReportError, is_change, percentile};

mod draw;
pub mod identify;
pub mod paper;

use draw::{Kind, Panel, Series, render};

const C_REF: RGBColor = RGBColor(40, 40, 40);
const C_REAL: RGBColor = RGBColor(31, 119, 180);
const C_SHADOW: RGBColor = RGBColor(255, 127, 14);
const C_GOOD: RGBColor = RGBColor(44, 160, 44);
const C_BAD: RGBColor = RGBColor(214, 39, 40);
const C_OTHER: RGBColor = RGBColor(148, 103, 189);
const C_GREY: RGBColor = RGBColor(160, 160, 160);

fn mm(v: f64) -> f64 {
    v * 1e3
}

/// Writes every plot the data allows into `dir`; returns the files written and, for each
/// plot skipped, why.
pub fn write_all(d: &ReportData, dir: &Path) -> Result<(Vec<PathBuf>, Vec<String>), ReportError> {
    let mut written = Vec::new();
    let mut skipped = Vec::new();
    let mut emit = |name: &str, panels: Option<Vec<Panel>>, why: &str| -> Result<(), ReportError> {
        match panels {
            Some(p) => {
                let path = dir.join(name);
                render(&path, &p)?;
                written.push(path);
            }
            None => skipped.push(format!("{name}: {why}")),
        }
        Ok(())
    };
    emit(
        "position.png",
        position(d),
        "no robot state in the recordings",
    )?;
    emit(
        "force_position.png",
        force_position(d),
        "no contact force above 1 N",
    )?;
    emit("hand_force.png", hand_force(d), "no operator recording")?;
    emit("ise.png", ise(d), "no tuning report (tuner off?)")?;
    emit(
        "convergence.png",
        convergence(d),
        "no search recorded (tuner off?)",
    )?;
    emit("gains.png", gains(d), "no robot state in the recordings")?;
    emit(
        "model.png",
        model(d),
        "no re-identification report (run --reidentify)",
    )?;
    emit(
        "rtt.png",
        rtt(d),
        "no round trip measured (no operator recording?)",
    )?;
    emit("link.png", link(d), "no link report in the recordings")?;
    Ok((written, skipped))
}

fn position(d: &ReportData) -> Option<Vec<Panel>> {
    if d.states.is_empty() {
        return None;
    }
    let sp: Vec<_> = d.states.iter().map(|p| (p.t_s, mm(p.setpoint_m))).collect();
    let real: Vec<_> = d.states.iter().map(|p| (p.t_s, mm(p.pos_m))).collect();
    let mut top = Panel {
        title: "Reference (setpoint applied), real (rig) and shadow (simulator) position".into(),
        x_label: "time [s]".into(),
        y_label: "position [mm]".into(),
        series: vec![
            Series::new("reference", C_REF, Kind::Line, sp),
            Series::new("real", C_REAL, Kind::Line, real),
        ],
        ..Panel::default()
    };
    let mut err = Panel {
        title: "Tracking error per judged window: reference − real and reference − shadow".into(),
        x_label: "time [s]".into(),
        y_label: "error [mm]".into(),
        ..Panel::default()
    };
    let (mut shadow, mut e_real, mut e_shadow) = (Vec::new(), Vec::new(), Vec::new());
    for w in &d.windows {
        let t = |i: usize| w.t0_s + i as f64 * w.dt_s;
        for (i, x) in w.shadow_m.iter().enumerate() {
            shadow.push((t(i), mm(*x)));
            if let Some(r) = w.ref_m.get(i) {
                e_shadow.push((t(i), mm(r - x)));
            }
        }
        for (i, (r, x)) in w.ref_m.iter().zip(&w.real_m).enumerate() {
            e_real.push((t(i), mm(r - x)));
        }
    }
    if !shadow.is_empty() {
        top.series.push(Series::new(
            "shadow (same gains)",
            C_SHADOW,
            Kind::Dots,
            shadow,
        ));
        err.series = vec![
            Series::new("reference − real", C_REAL, Kind::Dots, e_real),
            Series::new("reference − shadow", C_SHADOW, Kind::Dots, e_shadow),
        ];
        Some(vec![top, err])
    } else {
        Some(vec![top])
    }
}

fn force_position(d: &ReportData) -> Option<Vec<Panel>> {
    let contact: Vec<_> = d.states.iter().filter(|p| p.force_n > 1.0).collect();
    if contact.is_empty() {
        return None;
    }
    let squeeze = contact
        .iter()
        .filter(|p| p.vel_mps >= 0.0)
        .map(|p| (mm(p.pos_m), p.force_n))
        .collect();
    let release = contact
        .iter()
        .filter(|p| p.vel_mps < 0.0)
        .map(|p| (mm(p.pos_m), p.force_n))
        .collect();
    Some(vec![Panel {
        title: "Contact force against position (squeeze above release: hysteresis)".into(),
        x_label: "position [mm]".into(),
        y_label: "sensed force [N]".into(),
        series: vec![
            Series::new("squeeze (v ≥ 0)", C_BAD, Kind::Dots, squeeze),
            Series::new("release (v < 0)", C_REAL, Kind::Dots, release),
        ],
        legend_left: true,
        ..Panel::default()
    }])
}

fn hand_force(d: &ReportData) -> Option<Vec<Panel>> {
    if d.hand.is_empty() {
        return None;
    }
    let hand: Vec<_> = d.hand.iter().map(|h| (h.t_s, h.hand_n)).collect();
    let target: Vec<_> = d
        .hand
        .iter()
        .filter_map(|h| h.target_n.map(|f| (h.t_s, f)))
        .collect();
    let sensed: Vec<_> = d
        .hand
        .iter()
        .filter_map(|h| h.robot_force_n.map(|f| (h.t_s, f)))
        .collect();
    let pos: Vec<_> = d.hand.iter().map(|h| (h.t_s, mm(h.device_m))).collect();
    let sp: Vec<_> = d.hand.iter().map(|h| (h.t_s, mm(h.setpoint_m))).collect();
    Some(vec![
        Panel {
            title: "Force in the operator's hand".into(),
            x_label: "time [s]".into(),
            y_label: "force [N]".into(),
            series: vec![
                Series::new("commanded to the device", C_REAL, Kind::Line, hand),
                Series::new(
                    "target (sensed ÷ scale, clamped)",
                    C_SHADOW,
                    Kind::Line,
                    target,
                ),
            ],
            ..Panel::default()
        },
        Panel {
            title: "Sensed contact force at the robot (as received)".into(),
            x_label: "time [s]".into(),
            y_label: "force [N]".into(),
            series: vec![Series::new("sensed", C_BAD, Kind::Line, sensed)],
            ..Panel::default()
        },
        Panel {
            title: "Device position (from the device centre) and the setpoint sent (on the stroke)"
                .into(),
            x_label: "time [s]".into(),
            y_label: "position [mm]".into(),
            series: vec![
                Series::new("device", C_REAL, Kind::Line, pos),
                Series::new("setpoint", C_REF, Kind::Line, sp),
            ],
            ..Panel::default()
        },
    ])
}

fn ise(d: &ReportData) -> Option<Vec<Panel>> {
    if d.tuning.is_empty() {
        return None;
    }
    let real = d
        .tuning
        .iter()
        .map(|(t, r)| (*t, r.real_ise_m2s * 1e6))
        .collect();
    let cand = d
        .tuning
        .iter()
        .filter_map(|(t, r)| r.shadow_ise_m2s.map(|v| (*t, v * 1e6)))
        .collect();
    let marks = d
        .tuning
        .iter()
        .filter(|(_, r)| is_change(r.outcome))
        .map(|(t, r)| {
            (
                *t,
                if r.outcome == SwitchOutcome::Switched {
                    C_GOOD
                } else {
                    C_BAD
                },
            )
        })
        .collect();
    Some(vec![Panel {
        title: "ISE per window: rig, and the best candidate on the shadow (green: switch, red: roll-back)".into(),
        x_label: "time [s]".into(),
        y_label: "ISE [mm²·s] (log)".into(),
        log_y: true,
        series: vec![
            Series::new("rig (gains in use)", C_REAL, Kind::Step, real),
            Series::new("best candidate (shadow)", C_SHADOW, Kind::Dots, cand),
        ],
        marks,
        legend_left: true,
        ..Panel::default()
    }])
}

fn convergence(d: &ReportData) -> Option<Vec<Panel>> {
    let searched: Vec<_> = d
        .windows
        .iter()
        .filter(|w| !w.convergence.is_empty())
        .collect();
    if searched.is_empty() {
        return None;
    }
    let switched: std::collections::BTreeSet<u64> = d
        .decisions
        .iter()
        .filter(|x| x.outcome == SwitchOutcome::Switched)
        .map(|x| x.window)
        .collect();
    let mut series = Vec::new();
    let n = searched.len();
    // Every search in grey, the ones that led to a switch in colour, the last one in black.
    for (i, w) in searched.iter().enumerate() {
        let pts = w.convergence.iter().map(|c| (c[0], c[1] * 1e6)).collect();
        let (name, color) = if i + 1 == n {
            (format!("window {} (last)", w.window), C_REF)
        } else if switched.contains(&w.window) {
            (
                if series.iter().any(|s: &Series| s.color == C_GOOD) {
                    String::new()
                } else {
                    "searches that led to a switch".into()
                },
                C_GOOD,
            )
        } else {
            (
                if i == 0 {
                    "other searches".into()
                } else {
                    String::new()
                },
                C_GREY,
            )
        };
        series.push(Series::new(name, color, Kind::Step, pts));
    }
    // Draw grey first so the coloured ones stay on top.
    series.sort_by_key(|s| u8::from(s.color != C_GREY));
    Some(vec![Panel {
        title: format!(
            "BF-PSO convergence on the shadow: best ISE against evaluations ({n} searches)"
        ),
        x_label: "cost evaluations".into(),
        y_label: "best ISE [mm²·s] (log)".into(),
        log_y: true,
        series,
        ..Panel::default()
    }])
}

fn gains(d: &ReportData) -> Option<Vec<Panel>> {
    if d.states.is_empty() {
        return None;
    }
    let marks: Vec<_> = d
        .decisions
        .iter()
        .filter(|x| is_change(x.outcome))
        .map(|x| {
            (
                x.t_s,
                if x.outcome == SwitchOutcome::Switched {
                    C_GOOD
                } else {
                    C_BAD
                },
            )
        })
        .collect();
    let names = [
        ("K1 [V/m]", C_REAL),
        ("K2 [V/(m·s)]", C_SHADOW),
        ("K3 [V·s/m]", C_OTHER),
    ];
    Some(
        names
            .iter()
            .enumerate()
            .map(|(k, (name, c))| Panel {
                title: format!("{name} in use (marks: switch decisions)"),
                x_label: "time [s]".into(),
                y_label: (*name).into(),
                series: vec![Series::new(
                    "",
                    *c,
                    Kind::Step,
                    d.states.iter().map(|p| (p.t_s, p.gains[k])).collect(),
                )],
                marks: marks.clone(),
                ..Panel::default()
            })
            .collect(),
    )
}

/// The shadow's re-identified parameters over time, one panel each, relative to the shadow's
/// value at the first report: the posterior's mode and 95 % interval at each update, and the
/// value the shadow ran (steps; marks at the swaps).
fn model(d: &ReportData) -> Option<Vec<Panel>> {
    let first = d.models.iter().find(|(_, m)| !m.params.is_empty())?;
    let marks: Vec<_> = d
        .models
        .iter()
        .filter(|(_, m)| m.outcome == teleop_common::msg::ModelOutcome::Swapped)
        .map(|(t, _)| (*t, C_GOOD))
        .collect();
    let panels = first
        .1
        .params
        .iter()
        .filter(|p| p.shadow > 0.0)
        .map(|p0| {
            let series_of = |f: fn(&teleop_common::msg::ModelParam) -> f64| -> Vec<(f64, f64)> {
                d.models
                    .iter()
                    .filter_map(|(t, m)| {
                        let p = m.params.iter().find(|p| p.key == p0.key)?;
                        Some((*t, f(p) / p0.shadow))
                    })
                    .collect()
            };
            let mut series = vec![
                Series::new("mode", C_REAL, Kind::Line, series_of(|p| p.value)),
                Series::new("2.5 %", C_GREY, Kind::Line, series_of(|p| p.q025)),
                Series::new("97.5 %", C_GREY, Kind::Line, series_of(|p| p.q975)),
                Series::new("shadow", C_SHADOW, Kind::Step, series_of(|p| p.shadow)),
            ];
            // The emulated rig's truth over the same span, at the report's time axis.
            if let Some(truth) = d.rig_truth.as_ref() {
                let offset = d.loop_offset_s;
                let (t0, t1) = d
                    .models
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (t, _)| {
                        (a.min(*t), b.max(*t))
                    });
                let n = 200;
                let points: Vec<(f64, f64)> = (0..=n)
                    .filter_map(|i| {
                        let t = t0 + (t1 - t0) * i as f64 / n as f64;
                        Some((t, truth.value_at(&p0.key, t - offset)? / p0.shadow))
                    })
                    .collect();
                if !points.is_empty() {
                    series.push(Series::new("rig (truth)", C_REF, Kind::Line, points));
                }
            }
            Panel {
                title: format!(
                    "{}: posterior mode and 95 % interval; the shadow's value (marks: swaps)",
                    p0.key
                ),
                x_label: "time [s]".into(),
                y_label: format!("× {:.4e}", p0.shadow),
                series,
                marks: marks.clone(),
                ..Panel::default()
            }
        })
        .collect::<Vec<_>>();
    (!panels.is_empty()).then_some(panels)
}

fn rtt(d: &ReportData) -> Option<Vec<Panel>> {
    if d.rtt_us.is_empty() {
        return None;
    }
    let mut v = d.rtt_us.clone();
    crate::stats::sort(&mut v);
    let hi = percentile(&v, 0.999)?.max(1.0) * 1.2;
    let bins = 80usize;
    let w = hi / bins as f64;
    let mut counts = vec![0u64; bins];
    let mut over = 0u64;
    for x in &v {
        let b = (x / w) as usize;
        if b < bins {
            counts[b] += 1;
        } else {
            over += 1;
        }
    }
    let bars = counts
        .iter()
        .enumerate()
        .filter(|c| *c.1 > 0)
        .map(|(i, c)| ((i as f64 + 0.5) * w, *c as f64))
        .collect();
    let p = |q| percentile(&v, q).unwrap_or(f64::NAN);
    Some(vec![Panel {
        title: format!(
            "Round trip of {} robot states: p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs ({} beyond the plot)",
            v.len(),
            p(0.5),
            p(0.99),
            p(0.999),
            v.last().copied().unwrap_or(f64::NAN),
            over
        ),
        x_label: "round trip [µs] (operator-side, robot hold time removed)".into(),
        y_label: "states".into(),
        series: vec![Series::new("", C_REAL, Kind::Bars(w * 0.9), bars)],
        marks: vec![(p(0.5), C_GOOD), (p(0.99), C_SHADOW), (p(0.999), C_BAD)],
        ..Panel::default()
    }])
}

fn link_level(s: LinkState) -> f64 {
    match s {
        LinkState::Healthy => 0.0,
        LinkState::Degraded => 1.0,
        LinkState::Lost => 2.0,
    }
}

fn safety_level(s: SafetyState) -> f64 {
    match s {
        SafetyState::Disarmed => 0.0,
        SafetyState::Armed => 1.0,
        SafetyState::SpeedLimited => 2.0,
        SafetyState::Stopping => 3.0,
        SafetyState::Holding => 4.0,
        SafetyState::Faulted => 5.0,
    }
}

/// Keeps the first point, each change and the last point.
fn changes(points: impl Iterator<Item = (f64, f64)>) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    let mut last = None;
    for p in points {
        if out.last().is_none_or(|q| q.1 != p.1) {
            out.push(p);
        }
        last = Some(p);
    }
    if let Some(l) = last
        && out.last() != Some(&l)
    {
        out.push(l);
    }
    out
}

fn link(d: &ReportData) -> Option<Vec<Panel>> {
    if d.robot_link.is_empty() && d.operator_link.is_empty() {
        return None;
    }
    let mut series = Vec::new();
    for (name, links, c, off) in [
        ("robot side", &d.robot_link, C_REAL, 0.0),
        ("operator side", &d.operator_link, C_SHADOW, 0.1),
    ] {
        if !links.is_empty() {
            series.push(Series::new(
                name,
                c,
                Kind::Step,
                changes(
                    links
                        .iter()
                        .map(|l| (l.t_s, link_level(l.report.state) + off)),
                ),
            ));
        }
    }
    let mut panels = vec![Panel {
        title: "Link state as each station's monitor judged it".into(),
        x_label: "time [s]".into(),
        y_label: "".into(),
        series,
        y_names: vec![(0.0, "Healthy"), (1.0, "Degraded"), (2.0, "Lost")],
        ..Panel::default()
    }];
    let mut rtt = Vec::new();
    for (name, links, c) in [
        ("robot p99", &d.robot_link, C_REAL),
        ("operator p99", &d.operator_link, C_SHADOW),
    ] {
        if !links.is_empty() {
            rtt.push(Series::new(
                name,
                c,
                Kind::Line,
                links.iter().map(|l| (l.t_s, l.report.rtt_p99_us)).collect(),
            ));
        }
    }
    panels.push(Panel {
        title: "RTT 99th percentile since the start, as each 10 Hz link report gave it".into(),
        x_label: "time [s]".into(),
        y_label: "RTT p99 [µs]".into(),
        series: rtt,
        ..Panel::default()
    });
    if !d.states.is_empty() {
        panels.push(Panel {
            title: "Robot safety state".into(),
            x_label: "time [s]".into(),
            y_label: "".into(),
            series: vec![Series::new(
                "",
                C_BAD,
                Kind::Step,
                changes(d.states.iter().map(|p| (p.t_s, safety_level(p.safety)))),
            )],
            y_names: vec![
                (0.0, "Disarmed"),
                (1.0, "Armed"),
                (2.0, "SpeedLimited"),
                (3.0, "Stopping"),
                (4.0, "Holding"),
                (5.0, "Faulted"),
            ],
            ..Panel::default()
        });
    }
    Some(panels)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn change_points_keep_first_changes_and_last() {
        let c = changes([(0.0, 1.0), (1.0, 1.0), (2.0, 2.0), (3.0, 2.0)].into_iter());
        assert_eq!(c, vec![(0.0, 1.0), (2.0, 2.0), (3.0, 2.0)]);
    }
}
