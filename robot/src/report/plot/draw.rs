//! Drawing: a [`Panel`] of [`Series`] onto a bitmap (plotters), and the helpers the figures
//! use to shape their points (decimation, steps, ranges). Knows nothing of the recordings.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::super::data::ReportError;
use super::C_GREY;

/// DejaVu Sans (Bitstream Vera licence, `robot/assets/DejaVuSans-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../../../assets/DejaVuSans.ttf");

pub(super) const W: u32 = 1400;
pub(super) const PANEL_H: u32 = 420;

pub(super) fn register_font() -> Result<(), String> {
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
pub(super) enum Kind {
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
pub(super) struct Series {
    pub(super) name: String,
    pub(super) color: RGBColor,
    pub(super) kind: Kind,
    pub(super) points: Vec<(f64, f64)>,
}

impl Series {
    pub(super) fn new(
        name: impl Into<String>,
        color: RGBColor,
        kind: Kind,
        points: Vec<(f64, f64)>,
    ) -> Self {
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
pub(super) struct Panel {
    pub(super) title: String,
    pub(super) x_label: String,
    pub(super) y_label: String,
    /// Plot log10(y); labels show y.
    pub(super) log_y: bool,
    pub(super) series: Vec<Series>,
    /// Vertical marks: (x, colour).
    pub(super) marks: Vec<(f64, RGBColor)>,
    /// Tick labels for y (value, text) instead of numbers (state timelines).
    pub(super) y_names: Vec<(f64, &'static str)>,
    /// Legend in the upper left corner (default upper right).
    pub(super) legend_left: bool,
}

/// Keeps at most `2 · buckets` points: the first, lowest, highest and last of each bucket
/// along the slice, in order, so peaks survive.
pub(super) fn decimate(points: &[(f64, f64)], buckets: usize) -> Vec<(f64, f64)> {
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

pub(super) fn steps(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(points.len() * 2);
    for (i, p) in points.iter().enumerate() {
        if i > 0 {
            out.push((p.0, points[i - 1].1));
        }
        out.push(*p);
    }
    out
}

pub(super) fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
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

/// The panel's series ready to draw: positive values only on a log axis, finite points,
/// lines decimated to the plot's width, steps drawn as steps, y on the axis's scale.
fn prepared_series(p: &Panel) -> Vec<Series> {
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
    series
}

/// The axes' ranges `(x0, x1, y0, y1)` of the prepared `series`: padded, widened by a bar's
/// width, the named rows' when the y axis names them, never empty; `None` without data.
fn axes(p: &Panel, series: &[Series]) -> Option<(f64, f64, f64, f64)> {
    let xs = series.iter().flat_map(|s| s.points.iter().map(|q| q.0));
    let ys = series.iter().flat_map(|s| {
        s.points.iter().map(|q| q.1).chain(match s.kind {
            Kind::Bars(_) => Some(0.0),
            _ => None,
        })
    });
    let (Some((mut x0, mut x1)), Some((mut y0, mut y1))) = (range(xs), range(ys)) else {
        return None;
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
    Some((x0, x1, y0, y1))
}

/// The y axis's labels: the row's name, a power of ten on a log axis, else the value in at
/// most four decimals (or in exponent form outside [1e-3, 1e5)).
fn y_formatter(p: &Panel) -> impl Fn(&f64) -> String + use<> {
    let names = p.y_names.clone();
    let log_y = p.log_y;
    move |v: &f64| -> String {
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
    }
}

pub(super) fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    p: &Panel,
) -> Result<(), String> {
    let e = |x: plotters::drawing::DrawingAreaErrorKind<_>| x.to_string();
    let series = prepared_series(p);
    let Some((x0, x1, y0, y1)) = axes(p, &series) else {
        area.titled(&format!("{} — no data", p.title), ("sans-serif", 20))
            .map_err(e)?;
        return Ok(());
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(if p.y_names.is_empty() { 80 } else { 110 })
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    let y_fmt = y_formatter(p);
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
pub(super) fn render(path: &Path, panels: &[Panel]) -> Result<(), ReportError> {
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

/// Draws `panels` onto a grid of `cols` columns of `cell_w × cell_h` pixels each, row by row.
pub(super) fn render_grid(
    path: &Path,
    panels: &[Panel],
    cols: usize,
    cell_w: u32,
    cell_h: u32,
) -> Result<(), ReportError> {
    let out = |message: String| ReportError::Output {
        path: path.to_owned(),
        message,
    };
    register_font().map_err(out)?;
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols).max(1);
    let root =
        BitMapBackend::new(path, (cell_w * cols as u32, cell_h * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| out(e.to_string()))?;
    let areas = root.split_evenly((rows, cols));
    for (a, p) in areas.iter().zip(panels) {
        draw_panel(a, p).map_err(out)?;
    }
    root.present().map_err(|e| out(e.to_string()))?;
    Ok(())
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
    fn steps_hold_each_value_until_the_next_point() {
        assert_eq!(
            steps(&[(0.0, 1.0), (2.0, 2.0)]),
            vec![(0.0, 1.0), (2.0, 1.0), (2.0, 2.0)]
        );
    }
}
