//! The figures of `teleop-robot paper`: one PNG per figure of the paper it reproduces.

use std::path::Path;

use super::draw::{Kind, Panel, Series, decimate, render, render_grid};
use super::{C_BAD, C_GOOD, C_GREY, C_OTHER, C_REAL, C_REF, C_SHADOW, mm};
use crate::control::TICK_S;
use crate::paper::runs::{
    CONTACT_THRESHOLD_N, ContactRun, PointKind, SearchRun, TunedRun, ValidityRun, hand_force_n,
};
use crate::report::ReportError;
use teleop_common::msg::SwitchOutcome;

/// Points per line kept after decimation.
const BUCKETS: usize = 1500;

fn line(name: &str, color: plotters::style::RGBColor, pts: Vec<(f64, f64)>) -> Series {
    Series::new(name, color, Kind::Line, decimate(&pts, BUCKETS))
}

fn timed(t_s: &[f64], v: &[f64], scale: f64) -> Vec<(f64, f64)> {
    t_s.iter()
        .zip(v)
        .filter(|(_, y)| y.is_finite())
        .map(|(t, y)| (*t, y * scale))
        .collect()
}

/// Fig. 9: measured x, p1, p2 against the nominal (and identified) model, open loop.
pub fn validity(path: &Path, v: &ValidityRun) -> Result<(), ReportError> {
    let labels = [
        ("position", "x [mm]", 1e3),
        ("chamber 1 pressure", "p1 [MPa]", 1e-6),
        ("chamber 2 pressure", "p2 [MPa]", 1e-6),
    ];
    let panels = labels
        .iter()
        .enumerate()
        .map(|(c, (what, unit, scale))| {
            let mut series = vec![
                line(
                    "rig (measured)",
                    C_REF,
                    timed(&v.t_s, &v.measured[c], *scale),
                ),
                line(
                    "nominal model",
                    C_SHADOW,
                    timed(&v.t_s, &v.nominal[c], *scale),
                ),
            ];
            if let Some(id) = &v.identified {
                series.push(line(
                    "identified model",
                    C_REAL,
                    timed(&v.t_s, &id[c], *scale),
                ));
            }
            Panel {
                title: format!("{}: {what} ({})", v.name, v.description),
                x_label: "t [s]".into(),
                y_label: (*unit).into(),
                series,
                ..Panel::default()
            }
        })
        .collect::<Vec<_>>();
    render(path, &panels)
}

/// Figs. 10–11: every candidate each optimiser sent, in the K1–K2 and K1–K3 planes.
pub fn search(
    path: &Path,
    runs: &[SearchRun],
    bounds: ([f64; 3], [f64; 3]),
) -> Result<(), ReportError> {
    let mut panels = Vec::new();
    for r in runs {
        for (j, name) in [(1, "K2 [V/(m s)]"), (2, "K3 [V s/m]")] {
            let pick = |kind: PointKind| -> Vec<(f64, f64)> {
                r.points
                    .iter()
                    .filter(|p| p.kind == kind)
                    .map(|p| (p.k[0], p.k[j]))
                    .collect()
            };
            let frame = vec![(bounds.0[0], bounds.0[j]), (bounds.1[0], bounds.1[j])];
            panels.push(Panel {
                title: format!(
                    "{}: {} candidates ({} rejected, {} cut short)",
                    r.algo.name(),
                    r.points.len(),
                    r.count(PointKind::Rejected),
                    r.count(PointKind::CutShort)
                ),
                x_label: "K1 [V/m]".into(),
                y_label: name.into(),
                series: vec![
                    Series::new("box corners", C_GREY, Kind::Dots, frame),
                    Series::new("accepted", C_REAL, Kind::Dots, pick(PointKind::Accepted)),
                    Series::new("cut short", C_GREY, Kind::Dots, pick(PointKind::CutShort)),
                    Series::new("rejected", C_BAD, Kind::Dots, pick(PointKind::Rejected)),
                    Series::new("best", C_GOOD, Kind::Dots, vec![(r.best[0], r.best[j])]),
                ],
                ..Panel::default()
            });
        }
    }
    render_grid(path, &panels, 2, 900, 520)
}

/// Fig. 12: best shadow ISE against evaluations, each optimiser.
pub fn convergence(path: &Path, runs: &[SearchRun]) -> Result<(), ReportError> {
    let colours = [C_SHADOW, C_REAL, C_OTHER];
    let series = runs
        .iter()
        .zip(colours.iter().cycle())
        .map(|(r, c)| {
            let pts: Vec<(f64, f64)> = r
                .history
                .iter()
                .filter(|(_, v)| v.is_finite())
                .map(|(n, v)| (*n as f64, *v))
                .collect();
            Series::new(r.algo.name(), *c, Kind::Step, pts)
        })
        .collect();
    render(
        path,
        &[Panel {
            title: "optimisation convergence: best shadow ISE so far".into(),
            x_label: "evaluations".into(),
            y_label: "ISE [m²·s]".into(),
            log_y: true,
            series,
            ..Panel::default()
        }],
    )
}

/// Figs. 13–15: reference, shadow and real position; the tracking error; ISE per window,
/// tuned against gains A, with the switches.
pub fn tracking(path: &Path, run: &TunedRun) -> Result<(), ReportError> {
    let tr = &run.tuned.trace;
    let refs: Vec<(f64, f64)> = tr.iter().map(|t| (t.t_s, mm(t.ref_m))).collect();
    let real: Vec<(f64, f64)> = tr.iter().map(|t| (t.t_s, mm(t.x_m))).collect();
    let shadow: Vec<(f64, f64)> = run
        .tuned
        .shadow_paths
        .iter()
        .flat_map(|p| {
            p.x_m
                .iter()
                .enumerate()
                .map(move |(k, x)| (p.t0_s + k as f64 * TICK_S, mm(*x)))
        })
        .collect();
    let err: Vec<(f64, f64)> = tr.iter().map(|t| (t.t_s, mm(t.ref_m - t.x_m))).collect();
    let base_err: Vec<(f64, f64)> = run
        .baseline
        .trace
        .iter()
        .map(|t| (t.t_s, mm(t.ref_m - t.x_m)))
        .collect();
    let ps: Vec<(f64, f64)> = tr.iter().map(|t| (t.t_s, t.ps_pa * 1e-6)).collect();
    let marks: Vec<(f64, plotters::style::RGBColor)> = run
        .tuned
        .ledger
        .iter()
        .filter_map(|e| match e.outcome {
            SwitchOutcome::Switched => Some((e.t_s, C_GOOD)),
            SwitchOutcome::RolledBack => Some((e.t_s, C_BAD)),
            _ => None,
        })
        .collect();
    let ise = |r: &crate::tuning::offline::TuneReport| -> Vec<(f64, f64)> {
        r.windows.iter().map(|w| (w.t_s, w.real_ise_m2s)).collect()
    };
    let panels = [
        Panel {
            title: format!(
                "{}: reference, shadow and real position (green marks: switches)",
                run.scenario
            ),
            x_label: "t [s]".into(),
            y_label: "x [mm]".into(),
            series: vec![
                line("reference", C_REF, refs),
                line("shadow (gains in the loop)", C_SHADOW, shadow),
                line("real (rig)", C_REAL, real),
            ],
            marks: marks.clone(),
            ..Panel::default()
        },
        Panel {
            title: "tracking error".into(),
            x_label: "t [s]".into(),
            y_label: "ref − x [mm]".into(),
            series: vec![
                line("gains A throughout", C_GREY, base_err),
                line("tuned", C_REAL, err),
            ],
            marks: marks.clone(),
            ..Panel::default()
        },
        Panel {
            title: "real ISE per window".into(),
            x_label: "t [s]".into(),
            y_label: "ISE [m²·s]".into(),
            log_y: true,
            series: vec![
                Series::new("gains A throughout", C_GREY, Kind::Dots, ise(&run.baseline)),
                Series::new("tuned", C_REAL, Kind::Dots, ise(&run.tuned)),
            ],
            marks,
            ..Panel::default()
        },
        Panel {
            title: "supply pressure (measured)".into(),
            x_label: "t [s]".into(),
            y_label: "ps [MPa]".into(),
            series: vec![line("ps", C_OTHER, ps)],
            ..Panel::default()
        },
    ];
    render(path, &panels)
}

/// Figs. 21–22: the operator's reference and the slider's position; the sensor's force and
/// the force in the hand; the force–position loop.
pub fn contact(path: &Path, c: &ContactRun) -> Result<(), ReportError> {
    let tr = &c.report.trace;
    let refs: Vec<(f64, f64)> = tr.iter().map(|t| (t.t_s, mm(t.ref_m))).collect();
    let real: Vec<(f64, f64)> = tr.iter().map(|t| (t.t_s, mm(t.x_m))).collect();
    let force: Vec<(f64, f64)> = tr.iter().map(|t| (t.t_s, t.force_n)).collect();
    let hand: Vec<(f64, f64)> = tr
        .iter()
        .map(|t| (t.t_s, hand_force_n(t.force_n)))
        .collect();
    let loop_pts: Vec<(f64, f64)> = tr
        .iter()
        .filter(|t| t.force_n.abs() > CONTACT_THRESHOLD_N)
        .map(|t| (mm(t.x_m), t.force_n))
        .collect();
    let panels = [
        Panel {
            title: format!(
                "{}, tuner on: reference (operator) and slider position",
                c.scenario
            ),
            x_label: "t [s]".into(),
            y_label: "x [mm]".into(),
            series: vec![line("reference", C_REF, refs), line("slider", C_REAL, real)],
            ..Panel::default()
        },
        Panel {
            title: "force sensor".into(),
            x_label: "t [s]".into(),
            y_label: "F [N]".into(),
            series: vec![line("force sensor", C_SHADOW, force)],
            ..Panel::default()
        },
        Panel {
            title: "force in the hand (÷ 35, at most 7 N)".into(),
            x_label: "t [s]".into(),
            y_label: "F hand [N]".into(),
            series: vec![line("hand", C_OTHER, hand)],
            ..Panel::default()
        },
        Panel {
            title: "force–position (squeeze and release)".into(),
            x_label: "x [mm]".into(),
            y_label: "F [N]".into(),
            series: vec![Series::new(
                "contact",
                C_REAL,
                Kind::Dots,
                decimate(&loop_pts, BUCKETS),
            )],
            ..Panel::default()
        },
    ];
    render(path, &panels)
}
