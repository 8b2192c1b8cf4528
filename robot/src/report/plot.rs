//! The report's PNG plots (plotters, bitmap backend; text with the embedded DejaVu Sans, so
//! no system font library is needed).

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use teleop_common::msg::{LinkState, SafetyState, SwitchOutcome};

use super::data::{ReportData, ReportError, is_change, percentile};

/// DejaVu Sans (Bitstream Vera licence, `robot/assets/DejaVuSans-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

const W: u32 = 1400;
const PANEL_H: u32 = 420;

const C_REF: RGBColor = RGBColor(40, 40, 40);
const C_REAL: RGBColor = RGBColor(31, 119, 180);
const C_SHADOW: RGBColor = RGBColor(255, 127, 14);
const C_GOOD: RGBColor = RGBColor(44, 160, 44);
const C_BAD: RGBColor = RGBColor(214, 39, 40);
const C_OTHER: RGBColor = RGBColor(148, 103, 189);
const C_GREY: RGBColor = RGBColor(160, 160, 160);

fn register_font() -> Result<(), String> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .map_err(|_| "the embedded font is not a valid TrueType file".to_string());
    });
    result
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Line,
    /// Horizontal steps (value held until the next point).
    Step,
    /// Dots.
    Dots,
    /// Bars of the given width centred on x.
    Bars(f64),
}

/// One series of a panel.
#[derive(Debug, Clone)]
struct Series {
    name: String,
    color: RGBColor,
    kind: Kind,
    points: Vec<(f64, f64)>,
}

impl Series {
    fn new(name: impl Into<String>, color: RGBColor, kind: Kind, points: Vec<(f64, f64)>) -> Self {
        Series {
            name: name.into(),
            color,
            kind,
            points,
        }
    }
}

/// One chart.
#[derive(Debug, Clone, Default)]
struct Panel {
    title: String,
    x_label: String,
    y_label: String,
    /// Plot log10(y); labels show y.
    log_y: bool,
    series: Vec<Series>,
    /// Vertical marks: (x, colour).
    marks: Vec<(f64, RGBColor)>,
    /// Tick labels for y (value, text) instead of numbers (state timelines).
    y_names: Vec<(f64, &'static str)>,
    /// Legend in the upper left corner (default upper right).
    legend_left: bool,
}

/// Keeps at most `2 · buckets` points: the first, lowest, highest and last of each bucket
/// along the slice, in order, so peaks survive.
fn decimate(points: &[(f64, f64)], buckets: usize) -> Vec<(f64, f64)> {
    if points.len() <= 4 * buckets.max(1) {
        return points.to_vec();
    }
    let per = points.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(4 * buckets);
    for chunk in points.chunks(per) {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let mut idx = [0, lo, hi, chunk.len() - 1];
        idx.sort_unstable();
        let mut last = usize::MAX;
        for i in idx {
            if i != last {
                out.push(chunk[i]);
                last = i;
            }
        }
    }
    out
}

fn steps(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(points.len() * 2);
    for (i, p) in points.iter().enumerate() {
        if i > 0 {
            out.push((p.0, points[i - 1].1));
        }
        out.push(*p);
    }
    out
}

fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return None;
    }
    let pad = if hi > lo {
        (hi - lo) * 0.05
    } else {
        lo.abs().max(1.0) * 0.05
    };
    Some((lo - pad, hi + pad))
}

fn draw_panel(area: &DrawingArea<BitMapBackend<'_>, Shift>, p: &Panel) -> Result<(), String> {
    let e = |x: plotters::drawing::DrawingAreaErrorKind<_>| x.to_string();
    let ty = |y: f64| if p.log_y { y.max(1e-300).log10() } else { y };
    let mut series: Vec<Series> = p.series.clone();
    for s in &mut series {
        if p.log_y {
            s.points.retain(|q| q.1 > 0.0);
        }
        s.points.retain(|q| q.0.is_finite() && q.1.is_finite());
        if s.kind == Kind::Line || s.kind == Kind::Step {
            s.points = decimate(&s.points, W as usize);
        }
        if s.kind == Kind::Step {
            s.points = steps(&s.points);
        }
        for q in &mut s.points {
            q.1 = ty(q.1);
        }
    }
    let xs = series.iter().flat_map(|s| s.points.iter().map(|q| q.0));
    let ys = series.iter().flat_map(|s| {
        s.points.iter().map(|q| q.1).chain(match s.kind {
            Kind::Bars(_) => Some(0.0),
            _ => None,
        })
    });
    let (Some((mut x0, mut x1)), Some((mut y0, mut y1))) = (range(xs), range(ys)) else {
        area.titled(&format!("{} — no data", p.title), ("sans-serif", 20))
            .map_err(e)?;
        return Ok(());
    };
    if let Some(b) = series.iter().find_map(|s| match s.kind {
        Kind::Bars(w) => Some(w),
        _ => None,
    }) {
        x0 -= b;
        x1 += b;
    }
    if !p.y_names.is_empty() {
        y0 = p.y_names.iter().map(|n| n.0).fold(f64::INFINITY, f64::min) - 0.5;
        y1 = p
            .y_names
            .iter()
            .map(|n| n.0)
            .fold(f64::NEG_INFINITY, f64::max)
            + 0.5;
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = y0 + 1.0;
    }
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(if p.y_names.is_empty() { 80 } else { 110 })
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    let names = p.y_names.clone();
    let log_y = p.log_y;
    let y_fmt = move |v: &f64| -> String {
        if !names.is_empty() {
            return names
                .iter()
                .find(|n| (n.0 - v).abs() < 1e-9)
                .map_or(String::new(), |n| n.1.to_string());
        }
        if log_y {
            return format!("{:.1e}", 10f64.powf(*v));
        }
        let a = v.abs();
        if a != 0.0 && !(1e-3..1e5).contains(&a) {
            format!("{v:.1e}")
        } else {
            format!("{v:.4}")
                .trim_end_matches('0')
                .trim_end_matches('.')
                .to_string()
        }
    };
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .y_label_formatter(&y_fmt)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .light_line_style(RGBColor(235, 235, 235));
    if !p.y_names.is_empty() {
        mesh.y_labels(p.y_names.len() * 2 + 1);
    }
    mesh.draw().map_err(e)?;
    for &(x, c) in &p.marks {
        chart
            .draw_series(LineSeries::new(
                [(x, y0), (x, y1)],
                c.mix(0.6).stroke_width(1),
            ))
            .map_err(e)?;
    }
    let mut labelled = false;
    for s in &series {
        let c = s.color;
        let drawn = match s.kind {
            Kind::Line | Kind::Step => chart
                .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))
                .map_err(e)?,
            Kind::Dots => chart
                .draw_series(s.points.iter().map(|&q| Circle::new(q, 2, c.filled())))
                .map_err(e)?,
            Kind::Bars(w) => chart
                .draw_series(s.points.iter().map(|&(x, y)| {
                    Rectangle::new([(x - w / 2.0, 0.0), (x + w / 2.0, y)], c.mix(0.8).filled())
                }))
                .map_err(e)?,
        };
        if !s.name.is_empty() {
            labelled = true;
            drawn.label(s.name.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 22, y)], c.stroke_width(3))
            });
        }
    }
    if labelled {
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 15))
            .background_style(WHITE.mix(0.85))
            .border_style(C_GREY)
            .position(if p.legend_left {
                SeriesLabelPosition::UpperLeft
            } else {
                SeriesLabelPosition::UpperRight
            })
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

/// Draws `panels` one above the other into `path`.
fn render(path: &Path, panels: &[Panel]) -> Result<(), ReportError> {
    let out = |message: String| ReportError::Output {
        path: path.to_owned(),
        message,
    };
    register_font().map_err(out)?;
    let h = PANEL_H * panels.len().max(1) as u32;
    let root = BitMapBackend::new(path, (W, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| out(e.to_string()))?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (a, p) in areas.iter().zip(panels) {
        draw_panel(a, p).map_err(out)?;
    }
    root.present().map_err(|e| out(e.to_string()))?;
    Ok(())
}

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

fn rtt(d: &ReportData) -> Option<Vec<Panel>> {
    if d.rtt_us.is_empty() {
        return None;
    }
    let mut v = d.rtt_us.clone();
    v.sort_by(f64::total_cmp);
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
    fn decimation_keeps_the_peaks_and_the_ends() {
        let pts: Vec<_> = (0..10_000)
            .map(|i| (i as f64, if i == 4321 { 9.0 } else { (i % 7) as f64 * 0.1 }))
            .collect();
        let d = decimate(&pts, 100);
        assert!(d.len() <= 400, "{}", d.len());
        assert!(d.contains(&(4321.0, 9.0)));
        assert_eq!(d.first(), pts.first());
        assert_eq!(d.last(), pts.last());
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0));
    }

    #[test]
    fn change_points_keep_first_changes_and_last() {
        let c = changes([(0.0, 1.0), (1.0, 1.0), (2.0, 2.0), (3.0, 2.0)].into_iter());
        assert_eq!(c, vec![(0.0, 1.0), (2.0, 2.0), (3.0, 2.0)]);
        assert_eq!(
            steps(&[(0.0, 1.0), (2.0, 2.0)]),
            vec![(0.0, 1.0), (2.0, 1.0), (2.0, 2.0)]
        );
    }
}
