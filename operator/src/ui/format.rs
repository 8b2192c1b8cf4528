//! Formatting helpers and styles: every number goes through one of these, so unknown values
//! read "—".

use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders};

use super::{UNKNOWN, UiView};

// ---------------------------------------------------------------------------------------------
// Formatting helpers: every number goes through one of these, so unknown values read "—".

/// `Some(finite)` → the value, anything else → `None`.
pub(super) fn known(v: Option<f64>) -> Option<f64> {
    v.filter(|x| x.is_finite())
}

/// `x` with `decimals` decimals, or in exponent notation from a million up (so an absurd
/// value cannot fill the screen with digits). `x` must be finite.
pub(super) fn fixed(x: f64, decimals: usize, signed: bool) -> String {
    match (x.abs() >= 1.0e6, signed) {
        (true, false) => format!("{x:.2e}"),
        (true, true) => format!("{x:+.2e}"),
        (false, false) => format!("{x:.decimals$}"),
        (false, true) => format!("{x:+.decimals$}"),
    }
}

/// A number with about three significant digits (adapted to its size), or "—".
pub(super) fn num(x: f64) -> String {
    if !x.is_finite() {
        return UNKNOWN.to_owned();
    }
    let a = x.abs();
    let decimals = if a >= 1000.0 {
        0
    } else if a >= 100.0 {
        1
    } else {
        2
    };
    fixed(x, decimals, false)
}

/// A gain with three significant digits, or "—".
pub(super) fn gain(x: f64) -> String {
    if !x.is_finite() {
        return UNKNOWN.to_owned();
    }
    let a = x.abs();
    if a == 0.0 {
        "0".to_owned()
    } else if a >= 1000.0 {
        fixed(x, 0, false)
    } else if a >= 1.0e-3 {
        // 3 significant digits: decimals = 2 - floor(log10 |x|), at least 0.
        let decimals = (2.0 - a.log10().floor()).clamp(0.0, 6.0) as usize;
        format!("{x:.decimals$}")
    } else {
        format!("{x:.2e}")
    }
}

/// "1.23 ms" or "—".
pub(super) fn ms(v: Option<f64>) -> String {
    match known(v) {
        Some(x) => format!("{} ms", num(x)),
        None => UNKNOWN.to_owned(),
    }
}

/// Metres as "123.40 mm" or "—".
pub(super) fn mm(v: Option<f64>) -> String {
    match known(v.map(|x| x * 1000.0)) {
        Some(x) => format!("{} mm", fixed(x, 2, false)),
        None => UNKNOWN.to_owned(),
    }
}

/// A signed difference in metres as "+1.60 mm" or "—".
pub(super) fn mm_signed(v: Option<f64>) -> String {
    match known(v.map(|x| x * 1000.0)) {
        Some(x) => format!("{} mm", fixed(x, 2, true)),
        None => UNKNOWN.to_owned(),
    }
}

/// Newtons as "1.23 N" or "—".
pub(super) fn newton(x: f64) -> String {
    if x.is_finite() {
        format!("{} N", num(x))
    } else {
        UNKNOWN.to_owned()
    }
}

/// A fraction as "0.10 %" or "—".
pub(super) fn percent(v: Option<f64>) -> String {
    match known(v.map(|x| x * 100.0)) {
        Some(x) => format!("{} %", fixed(x, 2, false)),
        None => UNKNOWN.to_owned(),
    }
}

/// `num / den` clamped to [0, 1]; NaN, a non-positive or non-finite denominator → 0.
pub(super) fn ratio(num: f64, den: f64) -> f64 {
    if !(den.is_finite() && den > 0.0) {
        return 0.0;
    }
    let r = num / den;
    if r.is_nan() { 0.0 } else { r.clamp(0.0, 1.0) }
}

/// Text from the runtime made safe to draw: control characters become spaces, and only a
/// bounded prefix is kept (the screen cannot show more anyway).
pub(super) fn clean(s: &str) -> String {
    s.chars()
        .take(512)
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect::<String>()
        .trim()
        .to_owned()
}

/// Text or "—" when empty.
pub(super) fn or_unknown(s: &str) -> String {
    let c = clean(s);
    if c.is_empty() { UNKNOWN.to_owned() } else { c }
}

pub(super) const LABEL: Style = Style::new().fg(Color::Gray);
pub(super) const DIM: Style = Style::new().fg(Color::DarkGray);

pub(super) fn label(s: &str) -> Span<'static> {
    Span::styled(s.to_owned(), LABEL)
}

pub(super) fn value(s: String) -> Span<'static> {
    Span::styled(s, Style::new().add_modifier(Modifier::BOLD))
}

pub(super) fn panel(title: &str) -> Block<'static> {
    Block::default()
        .borders(Borders::ALL)
        .border_style(DIM)
        .title(Span::styled(
            format!(" {title} "),
            Style::new().fg(Color::Cyan).add_modifier(Modifier::BOLD),
        ))
}

/// The link state's colour: Healthy green, Degraded yellow, Lost red.
pub(super) fn link_color(state: &str) -> Color {
    match state.trim().to_ascii_lowercase().as_str() {
        "healthy" => Color::Green,
        "degraded" => Color::Yellow,
        "lost" => Color::Red,
        "" => Color::DarkGray,
        _ => Color::Magenta,
    }
}

/// The safety state's (background, foreground) colours: Armed green, Disarmed yellow,
/// Holding/Stopping/Faulted red, unknown-yet grey, anything else blue.
pub(super) fn safety_colors(state: &str) -> (Color, Color) {
    match state.trim().to_ascii_lowercase().as_str() {
        "armed" => (Color::Green, Color::Black),
        "disarmed" => (Color::Yellow, Color::Black),
        "holding" | "stopping" | "faulted" | "fault" | "stopped" | "estop" | "emergencystop" => {
            (Color::Red, Color::White)
        }
        "" => (Color::DarkGray, Color::White),
        _ => (Color::Blue, Color::White),
    }
}

/// The hand-force gauge colour: green up to the continuous rating, yellow above it, red at
/// the limit (or when clamped).
pub(super) fn force_color(view: &UiView) -> Color {
    let f = if view.force_hand_n.is_nan() {
        0.0
    } else {
        view.force_hand_n.abs()
    };
    let limit = view.force_limit_n;
    let cont = if view.force_continuous_n.is_finite() && view.force_continuous_n > 0.0 {
        view.force_continuous_n
    } else {
        limit
    };
    let at_limit = limit.is_finite() && limit > 0.0 && f >= 0.999 * limit;
    if at_limit || view.force_status.trim().eq_ignore_ascii_case("clamped") {
        Color::Red
    } else if cont.is_finite() && cont > 0.0 && f > cont {
        Color::Yellow
    } else {
        Color::Green
    }
}

pub(super) fn status_color(status: &str) -> Color {
    match status.trim().to_ascii_lowercase().as_str() {
        "rendering" => Color::Green,
        "clamped" => Color::Red,
        "faded" => Color::Yellow,
        _ => Color::Gray,
    }
}

pub(super) fn message_style(m: &str) -> Style {
    let l = m.to_ascii_lowercase();
    if ["error", "fault", "lost", "stop"]
        .iter()
        .any(|w| l.contains(w))
    {
        Style::new().fg(Color::Red)
    } else if ["warn", "degraded", "stale", "clamp"]
        .iter()
        .any(|w| l.contains(w))
    {
        Style::new().fg(Color::Yellow)
    } else {
        Style::new()
    }
}

/// A flag as "● name" (on, coloured) or "○ name" (off, dim).
pub(super) fn flag(name: &str, on: bool, on_color: Color) -> Span<'static> {
    if on {
        Span::styled(
            format!("● {name}"),
            Style::new().fg(on_color).add_modifier(Modifier::BOLD),
        )
    } else {
        Span::styled(format!("○ {name}"), DIM)
    }
}

/// Width of [`flags_line`] on one line.
pub(super) const FLAGS_WIDTH: u16 = 30;

pub(super) fn flags_line(view: &UiView) -> Line<'static> {
    let mut spans = flags_first(view);
    spans.push(Span::raw("  "));
    spans.push(flags_enabled(view));
    Line::from(spans)
}

pub(super) fn flags_first(view: &UiView) -> Vec<Span<'static>> {
    vec![
        flag("deadman", view.deadman, Color::Green),
        Span::raw("  "),
        flag("clutch", view.clutch, Color::Yellow),
    ]
}

pub(super) fn flags_enabled(view: &UiView) -> Span<'static> {
    flag("enabled", view.enabled, Color::Green)
}

/// The safety state as shown: upper case, or "—".
pub(super) fn safety_text(view: &UiView) -> String {
    let s = clean(&view.safety_state);
    if s.is_empty() {
        UNKNOWN.to_owned()
    } else {
        s.to_uppercase()
    }
}

pub(super) fn link_spans(view: &UiView) -> Vec<Span<'static>> {
    vec![Span::styled(
        or_unknown(&view.link_state),
        Style::new()
            .fg(link_color(&view.link_state))
            .add_modifier(Modifier::BOLD),
    )]
}

pub(super) fn alive_span(alive: bool) -> Span<'static> {
    if alive {
        Span::styled("● alive", Style::new().fg(Color::Green))
    } else {
        Span::styled(
            "○ not seen",
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        )
    }
}

pub(super) fn error_m(view: &UiView) -> Option<f64> {
    match (known(view.robot_pos_m), known(view.setpoint_m)) {
        (Some(p), Some(s)) => known(Some(p - s)),
        _ => None,
    }
}

/// A rating in newtons; one that is not positive is not known.
pub(super) fn rating(x: f64) -> String {
    if x > 0.0 {
        newton(x)
    } else {
        UNKNOWN.to_owned()
    }
}

pub(super) fn hand_force_label(view: &UiView) -> String {
    format!(
        "{} / {}",
        newton(view.force_hand_n),
        rating(view.force_limit_n)
    )
}

pub(super) fn keys_line() -> Line<'static> {
    let key = Style::new()
        .fg(Color::Black)
        .bg(Color::Cyan)
        .add_modifier(Modifier::BOLD);
    Line::from(vec![
        Span::styled(" a ", key),
        Span::raw(" arm/enable   "),
        Span::styled(" s ", key),
        Span::raw(" stop (also space)   "),
        Span::styled(" q ", key),
        Span::raw(" quit (also Esc)"),
    ])
}

/// The keys' help on the compact page.
pub(super) fn keys_compact() -> Line<'static> {
    Line::from(Span::styled("a arm  s stop  q quit", DIM))
}
