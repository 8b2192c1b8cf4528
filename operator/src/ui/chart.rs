//! The ROBOT panel's chart: the last [`CHART_SPAN_S`] of the robot's setpoint against its
//! position (mm), the tracking error below them, and a strip of the tuner's windows on the
//! same time axis (robot loop time). Pure drawing; non-finite points are left out.

use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Chart, Dataset, GraphType, Paragraph};

use super::format::{DIM, label};
use super::{CHART_SPAN_S, ChartView, ChartWindow, WindowKind};

/// The fewest rows the chart takes (legend, position, error with its time axis, strip).
pub(super) const CHART_MIN_HEIGHT: u16 = 9;

/// The narrowest area the chart takes.
pub(super) const CHART_MIN_WIDTH: u16 = 30;

/// Width of every y-axis label, so that the three rows share one time axis.
const Y_LABEL_W: usize = 6;

const SETPOINT: Color = Color::Cyan;
const POSITION: Color = Color::White;
const ERROR: Color = Color::Yellow;

/// How a window is drawn on the strip.
fn window_style(kind: WindowKind) -> (&'static str, Style) {
    match kind {
        WindowKind::Judged => ("▆", Style::new().fg(Color::Green)),
        WindowKind::Switched => ("█", Style::new().fg(Color::Cyan)),
        WindowKind::RolledBack => ("█", Style::new().fg(Color::Red)),
        WindowKind::Skipped => ("▂", Style::new().fg(Color::DarkGray)),
    }
}

/// The legend line: the traces and the windows' colours.
fn legend() -> Line<'static> {
    let mut spans = vec![
        label("last 10 s  "),
        Span::styled("━ set ", Style::new().fg(SETPOINT)),
        Span::styled("━ pos ", Style::new().fg(POSITION)),
        Span::styled("━ err ", Style::new().fg(ERROR)),
        label(" windows "),
    ];
    for (kind, name) in [
        (WindowKind::Judged, "judged "),
        (WindowKind::Switched, "switched "),
        (WindowKind::RolledBack, "rolled back "),
        (WindowKind::Skipped, "skipped"),
    ] {
        let (ch, style) = window_style(kind);
        spans.push(Span::styled(ch, style));
        spans.push(label(name));
    }
    Line::from(spans)
}

fn y_label(v: f64) -> Line<'static> {
    Line::from(format!("{v:>w$.1}", w = Y_LABEL_W))
}

/// `[lo, hi]` of `values` padded by a tenth (at least `min_pad`), or `None` if empty.
fn bounds(values: impl Iterator<Item = f64>, min_pad: f64) -> Option<[f64; 2]> {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !(lo.is_finite() && hi.is_finite()) {
        return None;
    }
    let pad = (0.1 * (hi - lo)).max(min_pad);
    Some([lo - pad, hi + pad])
}

/// The strip of windows: one cell per column of the time axis, each the window that covers
/// the column's middle (blank where none does).
fn strip(windows: &[ChartWindow], t0_s: f64, width: usize) -> Vec<Span<'static>> {
    (0..width)
        .map(|c| {
            let t = t0_s + (c as f64 + 0.5) / width as f64 * CHART_SPAN_S;
            match windows.iter().find(|w| w.t0_s <= t && t < w.t_s) {
                Some(w) => {
                    let (ch, style) = window_style(w.kind);
                    Span::styled(ch, style)
                }
                None => Span::styled(" ", DIM),
            }
        })
        .collect()
}

/// Draws `chart` into `area`: nothing when the area is smaller than
/// [`CHART_MIN_WIDTH`]×[`CHART_MIN_HEIGHT`], a note when there is nothing to draw yet.
pub(super) fn draw_chart(frame: &mut Frame, area: Rect, chart: &ChartView) {
    if area.height < CHART_MIN_HEIGHT || area.width < CHART_MIN_WIDTH {
        return;
    }
    let points: Vec<[f64; 3]> = chart
        .points
        .iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .copied()
        .collect();
    let err_h = (area.height / 4).max(4);
    let [legend_area, main, err_area, strip_area] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Min(3),
        Constraint::Length(err_h),
        Constraint::Length(1),
    ])
    .areas(area);
    frame.render_widget(Paragraph::new(legend()), legend_area);
    let Some(t1) = points.last().map(|p| p[0]) else {
        frame.render_widget(
            Paragraph::new(Span::styled("no robot state yet", DIM)),
            main,
        );
        return;
    };
    let t0 = t1 - CHART_SPAN_S;
    let shown: Vec<&[f64; 3]> = points.iter().filter(|p| p[0] >= t0).collect();
    let sp: Vec<(f64, f64)> = shown.iter().map(|p| (p[0], p[1] * 1e3)).collect();
    let pos: Vec<(f64, f64)> = shown.iter().map(|p| (p[0], p[2] * 1e3)).collect();
    let err: Vec<(f64, f64)> = shown.iter().map(|p| (p[0], (p[1] - p[2]) * 1e3)).collect();
    let x = [t0, t1];

    let y = bounds(sp.iter().chain(&pos).map(|p| p.1), 1.0).unwrap_or([0.0, 1.0]);
    let main_chart = Chart::new(vec![
        Dataset::default()
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(SETPOINT))
            .data(&sp),
        Dataset::default()
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(POSITION))
            .data(&pos),
    ])
    .x_axis(Axis::default().bounds(x))
    .y_axis(
        Axis::default()
            .bounds(y)
            .style(DIM)
            .labels([y_label(y[0]), y_label(y[1])]),
    )
    .legend_position(None);
    frame.render_widget(main_chart, main);

    let e_max = err.iter().map(|p| p.1.abs()).fold(0.1, f64::max);
    let err_chart = Chart::new(vec![
        Dataset::default()
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(ERROR))
            .data(&err),
    ])
    .x_axis(Axis::default().bounds(x).style(DIM).labels([
        Line::from("-10 s"),
        Line::from("-5 s"),
        Line::from("now"),
    ]))
    .y_axis(
        Axis::default()
            .bounds([-e_max, e_max])
            .style(DIM)
            .labels([y_label(-e_max), y_label(e_max)]),
    )
    .legend_position(None);
    frame.render_widget(err_chart, err_area);

    // The strip starts where the charts' plots do: after the y labels and the axis line.
    let offset = Y_LABEL_W + 1;
    let width = usize::from(strip_area.width).saturating_sub(offset);
    let mut spans = vec![Span::styled(
        format!("{:>w$}", "win ", w = offset),
        Style::new().fg(Color::Gray).add_modifier(Modifier::DIM),
    )];
    spans.extend(strip(&chart.windows, t0, width));
    frame.render_widget(Paragraph::new(Line::from(spans)), strip_area);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_strip_marks_each_column_with_the_window_over_it() {
        let w = [
            ChartWindow {
                t0_s: 0.0,
                t_s: 5.0,
                kind: WindowKind::Switched,
            },
            ChartWindow {
                t0_s: 5.0,
                t_s: 7.5,
                kind: WindowKind::Skipped,
            },
        ];
        let cells: String = strip(&w, 0.0, 8)
            .iter()
            .map(|s| s.content.to_string())
            .collect();
        assert_eq!(cells, "████▂▂  ");
        assert_eq!(bounds([].into_iter(), 1.0), None);
        assert_eq!(bounds([2.0, 2.0].into_iter(), 1.0), Some([1.0, 3.0]));
    }
}
