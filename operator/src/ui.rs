//! The operator station's terminal UI (ratatui).
//!
//! The runtime fills a plain [`UiView`] snapshot about 20 times per second and hands it to
//! [`draw`] (through [`TerminalUi::draw`] on a real terminal). Keys are mapped to [`UiAction`]s
//! by [`action_for`], which [`TerminalUi::poll_action`] applies to crossterm's events.
//!
//! The screen is one page: a header (station, time, device), a LINK panel, a ROBOT panel, a
//! SAFETY panel, a HAND FORCE panel, the last few messages and a footer with the keys. Below
//! [`FULL_MIN_WIDTH`]×[`FULL_MIN_HEIGHT`] cells it falls back to a compact page of plain lines,
//! the safety state first. Unknown values (`None`, NaN, ±∞) show as "—", never as 0, and no
//! input (any number, any string, any terminal size down to 0×0) makes [`draw`] panic.
//!
//! [`TerminalUi`] owns the real terminal: raw mode, the alternate screen and a hidden cursor,
//! all restored by its `Drop` (also when a panic unwinds through its owner, and, through a
//! panic hook like the one `ratatui::init` installs, before any panic message is printed).

use std::io::{IsTerminal, Stdout};
use std::sync::Once;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ratatui::Frame;
use ratatui::Terminal;
use ratatui::backend::CrosstermBackend;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use ratatui::crossterm::{cursor, execute, terminal};
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Gauge, Paragraph, Wrap};

/// Shown for every unknown value (`None`, NaN, ±∞, empty text).
pub const UNKNOWN: &str = "—";

/// Narrowest terminal that gets the full page with panels; narrower ones get the compact page.
pub const FULL_MIN_WIDTH: u16 = 64;

/// Lowest terminal that gets the full page with panels; lower ones get the compact page.
pub const FULL_MIN_HEIGHT: u16 = 20;

/// One snapshot of everything the screen shows, filled by the operator runtime ~20 times per
/// second. Plain data: the UI never reaches into the runtime.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UiView {
    /// Station time (s).
    pub t_s: f64,
    /// The haptic device, e.g. "simulated PHANTOM Premium 1.5".
    pub device_name: String,
    /// Link health: "Healthy" | "Degraded" | "Lost" | "" (not known yet).
    pub link_state: String,
    /// The robot's liveliness token is seen.
    pub robot_alive: bool,
    /// Round-trip time, median (ms).
    pub rtt_p50_ms: Option<f64>,
    /// Round-trip time, 99th percentile (ms).
    pub rtt_p99_ms: Option<f64>,
    /// Fraction of setpoints lost, 0..1.
    pub loss_frac: Option<f64>,
    /// Age of the newest robot state (ms).
    pub stale_ms: Option<f64>,
    /// The setpoint sent to the robot (m).
    pub setpoint_m: Option<f64>,
    /// The robot's measured position (m).
    pub robot_pos_m: Option<f64>,
    /// The slider's stroke (m): positions run 0..stroke on the gauge.
    pub stroke_m: f64,
    /// Force rendered in the operator's hand (N, signed).
    pub force_hand_n: f64,
    /// The device's peak force limit (N).
    pub force_limit_n: f64,
    /// The device's continuous force rating (N).
    pub force_continuous_n: f64,
    /// Force rendering status: "Rendering" | "Clamped" | "Faded".
    pub force_status: String,
    /// The passivity controller is adding damping right now.
    pub passivity_active: bool,
    /// The robot's sensed contact force (N).
    pub robot_force_n: Option<f64>,
    /// The robot's active gains K1, K2, K3.
    pub gains: Option<[f64; 3]>,
    /// One line of tuner progress, e.g. "window 12: switched to K1=.. (ISE -38 %)".
    pub tuner: Option<String>,
    /// The robot's safety state: "Armed" | "Stopping" | "Holding" | "Disarmed" | "Faulted" ...
    pub safety_state: String,
    /// Why the robot is in that state, e.g. "StaleCommand", "OperatorStop", or "".
    pub safety_reason: String,
    /// The deadman (stylus button) is pressed.
    pub deadman: bool,
    /// The clutch is held (indexing).
    pub clutch: bool,
    /// The UI's own enable (see [`UiAction::Arm`]).
    pub enabled: bool,
    /// Warnings and events, newest last; the screen shows the last few.
    pub messages: Vec<String>,
}

/// What a key asks the station to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum UiAction {
    /// Arm / enable (`a`).
    Arm,
    /// Stop (`s`, space).
    Stop,
    /// Quit the station (`q`, Esc, Ctrl-C).
    Quit,
}

/// Maps a key to its action: `a`/`A` → [`UiAction::Arm`], `s`/`S`/space → [`UiAction::Stop`],
/// `q`/`Q`/Esc/Ctrl-C → [`UiAction::Quit`]. Only presses count (releases and auto-repeats are
/// ignored). Stop is taken with any modifier held (it must never be swallowed); Arm and `q`
/// are not taken with Ctrl or Alt held, so a stray chord cannot arm the robot.
#[must_use]
pub fn action_for(key: KeyEvent) -> Option<UiAction> {
    if key.kind != KeyEventKind::Press {
        return None;
    }
    let chord = key
        .modifiers
        .intersects(KeyModifiers::CONTROL | KeyModifiers::ALT);
    match key.code {
        KeyCode::Char('s' | 'S' | ' ') => Some(UiAction::Stop),
        KeyCode::Char('c' | 'C') if key.modifiers.contains(KeyModifiers::CONTROL) => {
            Some(UiAction::Quit)
        }
        KeyCode::Esc => Some(UiAction::Quit),
        KeyCode::Char('q' | 'Q') if !chord => Some(UiAction::Quit),
        KeyCode::Char('a' | 'A') if !chord => Some(UiAction::Arm),
        _ => None,
    }
}

// ---------------------------------------------------------------------------------------------
// Formatting helpers: every number goes through one of these, so unknown values read "—".

/// `Some(finite)` → the value, anything else → `None`.
fn known(v: Option<f64>) -> Option<f64> {
    v.filter(|x| x.is_finite())
}

/// `x` with `decimals` decimals, or in exponent notation from a million up (so an absurd
/// value cannot fill the screen with digits). `x` must be finite.
fn fixed(x: f64, decimals: usize, signed: bool) -> String {
    match (x.abs() >= 1.0e6, signed) {
        (true, false) => format!("{x:.2e}"),
        (true, true) => format!("{x:+.2e}"),
        (false, false) => format!("{x:.decimals$}"),
        (false, true) => format!("{x:+.decimals$}"),
    }
}

/// A number with about three significant digits (adapted to its size), or "—".
fn num(x: f64) -> String {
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
fn gain(x: f64) -> String {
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
fn ms(v: Option<f64>) -> String {
    match known(v) {
        Some(x) => format!("{} ms", num(x)),
        None => UNKNOWN.to_owned(),
    }
}

/// Metres as "123.40 mm" or "—".
fn mm(v: Option<f64>) -> String {
    match known(v.map(|x| x * 1000.0)) {
        Some(x) => format!("{} mm", fixed(x, 2, false)),
        None => UNKNOWN.to_owned(),
    }
}

/// A signed difference in metres as "+1.60 mm" or "—".
fn mm_signed(v: Option<f64>) -> String {
    match known(v.map(|x| x * 1000.0)) {
        Some(x) => format!("{} mm", fixed(x, 2, true)),
        None => UNKNOWN.to_owned(),
    }
}

/// Newtons as "1.23 N" or "—".
fn newton(x: f64) -> String {
    if x.is_finite() {
        format!("{} N", num(x))
    } else {
        UNKNOWN.to_owned()
    }
}

/// A fraction as "0.10 %" or "—".
fn percent(v: Option<f64>) -> String {
    match known(v.map(|x| x * 100.0)) {
        Some(x) => format!("{} %", fixed(x, 2, false)),
        None => UNKNOWN.to_owned(),
    }
}

/// `num / den` clamped to [0, 1]; NaN, a non-positive or non-finite denominator → 0.
fn ratio(num: f64, den: f64) -> f64 {
    if !(den.is_finite() && den > 0.0) {
        return 0.0;
    }
    let r = num / den;
    if r.is_nan() { 0.0 } else { r.clamp(0.0, 1.0) }
}

/// Text from the runtime made safe to draw: control characters become spaces, and only a
/// bounded prefix is kept (the screen cannot show more anyway).
fn clean(s: &str) -> String {
    s.chars()
        .take(512)
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect::<String>()
        .trim()
        .to_owned()
}

/// Text or "—" when empty.
fn or_unknown(s: &str) -> String {
    let c = clean(s);
    if c.is_empty() { UNKNOWN.to_owned() } else { c }
}

const LABEL: Style = Style::new().fg(Color::Gray);
const DIM: Style = Style::new().fg(Color::DarkGray);

fn label(s: &str) -> Span<'static> {
    Span::styled(s.to_owned(), LABEL)
}

fn value(s: String) -> Span<'static> {
    Span::styled(s, Style::new().add_modifier(Modifier::BOLD))
}

fn panel(title: &str) -> Block<'static> {
    Block::default()
        .borders(Borders::ALL)
        .border_style(DIM)
        .title(Span::styled(
            format!(" {title} "),
            Style::new().fg(Color::Cyan).add_modifier(Modifier::BOLD),
        ))
}

/// The link state's colour: Healthy green, Degraded yellow, Lost red.
fn link_color(state: &str) -> Color {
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
fn safety_colors(state: &str) -> (Color, Color) {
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
fn force_color(view: &UiView) -> Color {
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

fn status_color(status: &str) -> Color {
    match status.trim().to_ascii_lowercase().as_str() {
        "rendering" => Color::Green,
        "clamped" => Color::Red,
        "faded" => Color::Yellow,
        _ => Color::Gray,
    }
}

fn message_style(m: &str) -> Style {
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
fn flag(name: &str, on: bool, on_color: Color) -> Span<'static> {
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
const FLAGS_WIDTH: u16 = 30;

fn flags_line(view: &UiView) -> Line<'static> {
    let mut spans = flags_first(view);
    spans.push(Span::raw("  "));
    spans.push(flags_enabled(view));
    Line::from(spans)
}

fn flags_first(view: &UiView) -> Vec<Span<'static>> {
    vec![
        flag("deadman", view.deadman, Color::Green),
        Span::raw("  "),
        flag("clutch", view.clutch, Color::Yellow),
    ]
}

fn flags_enabled(view: &UiView) -> Span<'static> {
    flag("enabled", view.enabled, Color::Green)
}

/// The safety state as shown: upper case, or "—".
fn safety_text(view: &UiView) -> String {
    let s = clean(&view.safety_state);
    if s.is_empty() {
        UNKNOWN.to_owned()
    } else {
        s.to_uppercase()
    }
}

fn link_spans(view: &UiView) -> Vec<Span<'static>> {
    vec![Span::styled(
        or_unknown(&view.link_state),
        Style::new()
            .fg(link_color(&view.link_state))
            .add_modifier(Modifier::BOLD),
    )]
}

fn alive_span(alive: bool) -> Span<'static> {
    if alive {
        Span::styled("● alive", Style::new().fg(Color::Green))
    } else {
        Span::styled(
            "○ not seen",
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        )
    }
}

fn error_m(view: &UiView) -> Option<f64> {
    match (known(view.robot_pos_m), known(view.setpoint_m)) {
        (Some(p), Some(s)) => known(Some(p - s)),
        _ => None,
    }
}

/// A rating in newtons; one that is not positive is not known.
fn rating(x: f64) -> String {
    if x > 0.0 {
        newton(x)
    } else {
        UNKNOWN.to_owned()
    }
}

fn hand_force_label(view: &UiView) -> String {
    format!(
        "{} / {}",
        newton(view.force_hand_n),
        rating(view.force_limit_n)
    )
}

fn keys_line() -> Line<'static> {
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
fn keys_compact() -> Line<'static> {
    Line::from(Span::styled("a arm  s stop  q quit", DIM))
}

// ---------------------------------------------------------------------------------------------
// Drawing.

/// Renders one screen of `view` into `frame`. Uses the full page with panels from
/// [`FULL_MIN_WIDTH`]×[`FULL_MIN_HEIGHT`] cells up (growing with the terminal), a compact
/// page below. Never panics.
pub fn draw(frame: &mut Frame, view: &UiView) {
    let area = frame.area();
    if area.is_empty() {
        return;
    }
    if area.width < FULL_MIN_WIDTH || area.height < FULL_MIN_HEIGHT {
        draw_compact(frame, area, view);
        return;
    }

    // Header and footer take a line each; the panels take about two thirds of the rest (at
    // least 14 lines), the messages the remainder.
    let avail = area.height.saturating_sub(2);
    let body_h = (avail - avail / 3).max(14).min(avail.saturating_sub(4));
    let [header, body, messages, footer] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(body_h),
        Constraint::Min(0),
        Constraint::Length(1),
    ])
    .areas(area);

    draw_header(frame, header, view);
    let [left, right] =
        Layout::horizontal([Constraint::Percentage(55), Constraint::Percentage(45)]).areas(body);
    let [link, robot] = Layout::vertical([Constraint::Length(5), Constraint::Min(0)]).areas(left);
    let [safety, force] =
        Layout::vertical([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(right);
    draw_link(frame, link, view);
    draw_robot(frame, robot, view);
    draw_safety(frame, safety, view);
    draw_force(frame, force, view);
    draw_messages(frame, messages, view);
    frame.render_widget(Paragraph::new(keys_line()), footer);
}

fn draw_header(frame: &mut Frame, area: Rect, view: &UiView) {
    let bar = Style::new().fg(Color::White).bg(Color::Blue);
    let t = if view.t_s.is_finite() {
        format!("t {} s", fixed(view.t_s, 2, false))
    } else {
        format!("t {UNKNOWN}")
    };
    let line = Line::from(vec![
        Span::styled(" OPERATOR STATION ", bar.add_modifier(Modifier::BOLD)),
        Span::styled("│ ", bar),
        Span::styled(t, bar.add_modifier(Modifier::BOLD)),
        Span::styled(" │ device ", bar),
        Span::styled(or_unknown(&view.device_name), bar),
    ]);
    frame.render_widget(Paragraph::new(line).style(bar), area);
}

fn draw_link(frame: &mut Frame, area: Rect, view: &UiView) {
    let mut state = vec![label("state ")];
    state.extend(link_spans(view));
    state.push(label("   robot "));
    state.push(alive_span(view.robot_alive));
    let lines = vec![
        Line::from(state),
        Line::from(vec![
            label("RTT p50 "),
            value(ms(view.rtt_p50_ms)),
            label("   p99 "),
            value(ms(view.rtt_p99_ms)),
        ]),
        Line::from(vec![
            label("loss "),
            value(percent(view.loss_frac)),
            label("   stale "),
            value(ms(view.stale_ms)),
        ]),
    ];
    frame.render_widget(Paragraph::new(lines).block(panel("LINK")), area);
}

/// The stroke track: `━` up to the robot's position, `●` at it, `┃` at the setpoint, `─`
/// beyond. Unknown marks are left out.
fn stroke_track(width: usize, pos: Option<f64>, sp: Option<f64>) -> Vec<Span<'static>> {
    if width == 0 {
        return Vec::new();
    }
    let last = width - 1;
    let col = |r: f64| -> usize { ((r * last as f64).round() as usize).min(last) };
    let pos_col = pos.map(col);
    let sp_col = sp.map(col);
    let fill = Style::new().fg(Color::Blue);
    let empty = DIM;
    let head = Style::new().fg(Color::White).add_modifier(Modifier::BOLD);
    let mark = Style::new().fg(Color::Cyan).add_modifier(Modifier::BOLD);
    (0..width)
        .map(|i| {
            if Some(i) == pos_col {
                Span::styled("●", head)
            } else if Some(i) == sp_col {
                Span::styled("┃", mark)
            } else if pos_col.is_some_and(|p| i < p) {
                Span::styled("━", fill)
            } else {
                Span::styled("─", empty)
            }
        })
        .collect()
}

fn draw_robot(frame: &mut Frame, area: Rect, view: &UiView) {
    let block = panel("ROBOT").title_top(
        Line::from(vec![
            Span::styled(
                " ● ",
                Style::new().fg(Color::White).add_modifier(Modifier::BOLD),
            ),
            Span::styled("robot ", DIM),
            Span::styled(
                "┃ ",
                Style::new().fg(Color::Cyan).add_modifier(Modifier::BOLD),
            ),
            Span::styled("setpoint ", DIM),
        ])
        .right_aligned(),
    );
    let inner = block.inner(area);
    frame.render_widget(block, area);
    if inner.is_empty() {
        return;
    }

    let stroke = view.stroke_m;
    let stroke_known = stroke.is_finite() && stroke > 0.0;
    let on_stroke = |v: Option<f64>| known(v).filter(|_| stroke_known).map(|x| ratio(x, stroke));
    let stroke_end = match known(Some(stroke * 1000.0)).filter(|_| stroke_known) {
        Some(s) => format!(" {} mm", fixed(s, 0, false)),
        None => format!(" {UNKNOWN}"),
    };
    let track_w = usize::from(inner.width)
        .saturating_sub(2)
        .saturating_sub(stroke_end.chars().count());
    let mut track = vec![label("0 ")];
    track.extend(stroke_track(
        track_w,
        on_stroke(view.robot_pos_m),
        on_stroke(view.setpoint_m),
    ));
    track.push(label(&stroke_end));

    let gains = match view.gains {
        Some([k1, k2, k3]) => vec![
            label("gains K1 "),
            value(gain(k1)),
            label("  K2 "),
            value(gain(k2)),
            label("  K3 "),
            value(gain(k3)),
        ],
        None => vec![label("gains "), value(UNKNOWN.to_owned())],
    };
    let contact = match known(view.robot_force_n) {
        Some(f) => newton(f),
        None => UNKNOWN.to_owned(),
    };
    let mut lines = vec![
        Line::from(vec![
            label("pos "),
            value(mm(view.robot_pos_m)),
            label("   set "),
            value(mm(view.setpoint_m)),
        ]),
        Line::from(vec![
            label("err "),
            value(mm_signed(error_m(view))),
            label("   force "),
            value(contact),
        ]),
        Line::from(track),
        Line::from(gains),
    ];
    let tuner = view
        .tuner
        .as_deref()
        .map(clean)
        .filter(|t| !t.is_empty())
        .unwrap_or_else(|| UNKNOWN.to_owned());
    lines.push(Line::from(vec![label("tuner "), Span::raw(tuner)]));
    frame.render_widget(Paragraph::new(lines).wrap(Wrap { trim: true }), inner);
}

fn draw_safety(frame: &mut Frame, area: Rect, view: &UiView) {
    let block = panel("SAFETY");
    let inner = block.inner(area);
    frame.render_widget(block, area);
    if inner.is_empty() {
        return;
    }
    let (bg, fg) = safety_colors(&view.safety_state);
    let bar_style = Style::new().bg(bg).fg(fg).add_modifier(Modifier::BOLD);
    let state = safety_text(view);
    let reason = clean(&view.safety_reason);
    let hint = !view.enabled;

    // The coloured state bar takes all that the flags (and the hint) leave.
    let flags_h = if inner.width >= FLAGS_WIDTH { 1 } else { 2 };
    let below = flags_h + u16::from(hint);
    let bar_h = inner.height.saturating_sub(below).max(1);
    let [bar, rest] =
        Layout::vertical([Constraint::Length(bar_h), Constraint::Min(0)]).areas(inner);

    let mut text: Vec<Line> = Vec::new();
    if bar_h >= 2 && !reason.is_empty() {
        text.push(Line::from(state));
        text.push(Line::from(reason).style(Style::new().bg(bg).fg(fg)));
    } else if reason.is_empty() {
        text.push(Line::from(state));
    } else {
        text.push(Line::from(format!("{state} · {reason}")));
    }
    let pad = bar_h.saturating_sub(text.len() as u16) / 2;
    let mut padded: Vec<Line> = (0..pad).map(|_| Line::from("")).collect();
    padded.extend(text);
    frame.render_widget(
        Paragraph::new(padded)
            .style(bar_style)
            .alignment(Alignment::Center),
        bar,
    );

    let mut lines = if flags_h == 1 {
        vec![flags_line(view)]
    } else {
        vec![
            Line::from(flags_first(view)),
            Line::from(flags_enabled(view)),
        ]
    };
    if hint {
        lines.push(Line::from(Span::styled(
            "press a to arm/enable",
            Style::new().fg(Color::Yellow),
        )));
    }
    frame.render_widget(Paragraph::new(lines), rest);
}

fn draw_force(frame: &mut Frame, area: Rect, view: &UiView) {
    let block = panel("HAND FORCE");
    let inner = block.inner(area);
    frame.render_widget(block, area);
    if inner.is_empty() {
        return;
    }
    let gauge_h = inner.height.saturating_sub(2).max(1);
    let [gauge_area, rest] =
        Layout::vertical([Constraint::Length(gauge_h), Constraint::Min(0)]).areas(inner);
    let magnitude = if view.force_hand_n.is_nan() {
        0.0
    } else {
        view.force_hand_n.abs()
    };
    let gauge = Gauge::default()
        .ratio(ratio(magnitude, view.force_limit_n))
        .label(Span::styled(
            hand_force_label(view),
            Style::new().add_modifier(Modifier::BOLD),
        ))
        .use_unicode(true)
        .gauge_style(Style::new().fg(force_color(view)).bg(Color::Black));
    frame.render_widget(gauge, gauge_area);

    let passivity = if view.passivity_active {
        Span::styled(
            " passivity damping ",
            Style::new()
                .fg(Color::Black)
                .bg(Color::Magenta)
                .add_modifier(Modifier::BOLD),
        )
    } else {
        Span::styled("passivity idle", DIM)
    };
    let lines = vec![
        Line::from(vec![
            label("status "),
            Span::styled(
                or_unknown(&view.force_status),
                Style::new()
                    .fg(status_color(&view.force_status))
                    .add_modifier(Modifier::BOLD),
            ),
            label("   cont. "),
            value(rating(view.force_continuous_n)),
        ]),
        Line::from(passivity),
    ];
    frame.render_widget(Paragraph::new(lines), rest);
}

/// The last `n` messages (newest last), cleaned.
fn last_messages(view: &UiView, n: usize) -> Vec<Line<'static>> {
    let start = view.messages.len().saturating_sub(n);
    view.messages
        .get(start..)
        .unwrap_or_default()
        .iter()
        .map(|m| {
            let c = clean(m);
            let style = message_style(&c);
            Line::from(Span::styled(c, style))
        })
        .collect()
}

fn draw_messages(frame: &mut Frame, area: Rect, view: &UiView) {
    let block = panel("MESSAGES");
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let mut lines = last_messages(view, usize::from(inner.height));
    if lines.is_empty() {
        lines.push(Line::from(Span::styled("(none)", DIM)));
    }
    frame.render_widget(Paragraph::new(lines), inner);
}

/// The page for small terminals: one line per panel, most important first, keys last.
fn draw_compact(frame: &mut Frame, area: Rect, view: &UiView) {
    let (bg, fg) = safety_colors(&view.safety_state);
    let reason = clean(&view.safety_reason);
    let safety = if reason.is_empty() {
        safety_text(view)
    } else {
        format!("{} {reason}", safety_text(view))
    };
    let mut link = link_spans(view);
    let bare = |v: Option<f64>| known(v).map_or_else(|| UNKNOWN.to_owned(), num);
    link.push(Span::raw(format!(
        " rtt {}/{} ms loss {}",
        bare(view.rtt_p50_ms),
        bare(view.rtt_p99_ms),
        percent(view.loss_frac)
    )));
    let mut force = vec![
        label("hand "),
        Span::styled(hand_force_label(view), Style::new().fg(force_color(view))),
        Span::raw(" "),
        Span::raw(or_unknown(&view.force_status)),
    ];
    if view.passivity_active {
        force.push(Span::styled(
            " passivity damping",
            Style::new().fg(Color::Magenta),
        ));
    }
    let mut lines = vec![
        Line::from(Span::styled(
            safety,
            Style::new().bg(bg).fg(fg).add_modifier(Modifier::BOLD),
        )),
        Line::from(link),
        Line::from(vec![
            label("pos "),
            Span::raw(format!(
                "{} set {} err {}",
                mm(view.robot_pos_m),
                mm(view.setpoint_m),
                mm_signed(error_m(view))
            )),
        ]),
        Line::from(force),
        flags_line(view),
    ];
    let h = usize::from(area.height);
    if h >= 2 {
        // Room left for messages between the panel lines and the keys line.
        let spare = h.saturating_sub(lines.len() + 1);
        lines.extend(last_messages(view, spare));
        lines.truncate(h - 1);
        lines.push(keys_compact());
    }
    frame.render_widget(Paragraph::new(lines), area);
}

// ---------------------------------------------------------------------------------------------
// The real terminal.

/// Why the terminal UI could not start or run.
#[derive(Debug, thiserror::Error)]
pub enum UiError {
    /// Standard output is not a terminal.
    #[error("the terminal UI needs a terminal; use --headless")]
    NotATerminal,
    /// Another [`TerminalUi`] is already running in this process.
    #[error("the terminal UI is already running")]
    AlreadyRunning,
    /// Reading from or writing to the terminal failed.
    #[error("terminal I/O: {0}")]
    Io(#[from] std::io::Error),
}

/// The terminal is in raw mode / on the alternate screen because of a [`TerminalUi`].
static ACTIVE: AtomicBool = AtomicBool::new(false);
static PANIC_HOOK: Once = Once::new();

/// Puts the terminal back: raw mode off, main screen, cursor shown. Best effort: every step
/// is tried even when an earlier one fails. Only acts while a [`TerminalUi`] is active.
fn restore_terminal() {
    if ACTIVE.swap(false, Ordering::SeqCst) {
        let _ = terminal::disable_raw_mode();
        let mut out = std::io::stdout();
        let _ = execute!(out, terminal::LeaveAlternateScreen);
        let _ = execute!(out, cursor::Show);
    }
}

/// Like `ratatui::init`'s: restore the terminal before the panic message is printed (so it is
/// not lost on the alternate screen), then run the previous hook. Installed once.
fn install_panic_hook() {
    PANIC_HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            restore_terminal();
            previous(info);
        }));
    });
}

/// Restores the terminal when dropped; owned by [`TerminalUi`] and declared after its
/// `Terminal`, so it runs last.
#[derive(Debug)]
struct RestoreGuard;

impl Drop for RestoreGuard {
    fn drop(&mut self) {
        restore_terminal();
    }
}

/// The station's real terminal: raw mode, the alternate screen, a hidden cursor. Dropping it
/// restores all three, on every path (an error return, a panic unwinding through its owner).
#[derive(Debug)]
pub struct TerminalUi {
    terminal: Terminal<CrosstermBackend<Stdout>>,
    _restore: RestoreGuard,
}

impl TerminalUi {
    /// Takes over the terminal: raw mode, alternate screen, hidden cursor.
    ///
    /// # Errors
    /// [`UiError::NotATerminal`] when stdout is not a terminal, [`UiError::AlreadyRunning`]
    /// when another `TerminalUi` is alive, [`UiError::Io`] when the terminal refuses (the
    /// terminal is restored before returning).
    pub fn start() -> Result<TerminalUi, UiError> {
        if !std::io::stdout().is_terminal() {
            return Err(UiError::NotATerminal);
        }
        if ACTIVE
            .compare_exchange(false, true, Ordering::SeqCst, Ordering::SeqCst)
            .is_err()
        {
            return Err(UiError::AlreadyRunning);
        }
        // From here on, dropping the guard (on any early return) undoes whatever was done.
        let restore = RestoreGuard;
        install_panic_hook();
        terminal::enable_raw_mode()?;
        // Cleared here rather than with `Terminal::clear`, which asks the terminal for the
        // cursor position (and waits seconds for an answer from a terminal that gives none).
        execute!(
            std::io::stdout(),
            terminal::EnterAlternateScreen,
            terminal::Clear(terminal::ClearType::All),
            cursor::Hide
        )?;
        let mut term = Terminal::new(CrosstermBackend::new(std::io::stdout()))?;
        term.hide_cursor()?;
        Ok(TerminalUi {
            terminal: term,
            _restore: restore,
        })
    }

    /// Draws one screen of `view` (resizing to the terminal first).
    ///
    /// # Errors
    /// [`UiError::Io`] when writing to the terminal fails.
    pub fn draw(&mut self, view: &UiView) -> Result<(), UiError> {
        self.terminal.draw(|frame| draw(frame, view))?;
        Ok(())
    }

    /// Waits at most `timeout` for a key that maps to an action and returns it; `None` when
    /// none came. Other events (resizes, unmapped keys, releases) are consumed and ignored;
    /// the next [`TerminalUi::draw`] picks up a new size by itself.
    ///
    /// # Errors
    /// [`UiError::Io`] when reading the terminal's events fails.
    pub fn poll_action(&mut self, timeout: Duration) -> Result<Option<UiAction>, UiError> {
        let deadline = Instant::now().checked_add(timeout);
        // Bounded, so a flood of events cannot hold the caller far beyond the deadline.
        for _ in 0..256 {
            let remaining = match deadline {
                Some(d) => d.saturating_duration_since(Instant::now()),
                None => timeout,
            };
            if !event::poll(remaining)? {
                return Ok(None);
            }
            if let Event::Key(key) = event::read()?
                && let Some(action) = action_for(key)
            {
                return Ok(Some(action));
            }
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::buffer::Buffer;

    /// The buffer's text, one `String` per row, rows joined by '\n'.
    fn buffer_text(buf: &Buffer) -> String {
        let area = buf.area;
        let mut out = String::new();
        for y in area.top()..area.bottom() {
            for x in area.left()..area.right() {
                out.push_str(buf[(x, y)].symbol());
            }
            out.push('\n');
        }
        out
    }

    fn render(view: &UiView, w: u16, h: u16) -> Buffer {
        let mut term = Terminal::new(TestBackend::new(w, h)).unwrap();
        term.draw(|f| draw(f, view)).unwrap();
        term.backend().buffer().clone()
    }

    fn render_text(view: &UiView, w: u16, h: u16) -> String {
        buffer_text(&render(view, w, h))
    }

    fn typical() -> UiView {
        UiView {
            t_s: 12.345,
            device_name: "simulated PHANTOM Premium 1.5".into(),
            link_state: "Healthy".into(),
            robot_alive: true,
            rtt_p50_ms: Some(1.234),
            rtt_p99_ms: Some(4.561),
            loss_frac: Some(0.001),
            stale_ms: Some(12.0),
            setpoint_m: Some(0.125),
            robot_pos_m: Some(0.1234),
            stroke_m: 0.3,
            force_hand_n: 1.234,
            force_limit_n: 3.3,
            force_continuous_n: 0.88,
            force_status: "Rendering".into(),
            passivity_active: true,
            robot_force_n: Some(42.0),
            gains: Some([1.2, 0.35, 0.01]),
            tuner: Some("window 12: switched to K1=1.20 (ISE -38 %)".into()),
            safety_state: "Armed".into(),
            safety_reason: String::new(),
            deadman: true,
            clutch: false,
            enabled: true,
            messages: (1..=12).map(|i| format!("event {i}")).collect(),
        }
    }

    fn unknown() -> UiView {
        UiView {
            t_s: f64::NAN,
            rtt_p50_ms: None,
            rtt_p99_ms: Some(f64::NAN),
            loss_frac: Some(f64::INFINITY),
            stale_ms: None,
            setpoint_m: Some(f64::NEG_INFINITY),
            robot_pos_m: None,
            stroke_m: f64::NAN,
            force_hand_n: f64::NAN,
            force_limit_n: f64::NAN,
            force_continuous_n: f64::NAN,
            robot_force_n: Some(f64::NAN),
            gains: Some([f64::NAN, f64::INFINITY, -0.0]),
            ..UiView::default()
        }
    }

    fn assert_has(text: &str, needle: &str) {
        assert!(text.contains(needle), "{needle:?} not on screen:\n{text}");
    }

    fn assert_typical(text: &str) {
        for needle in [
            "OPERATOR STATION",
            "t 12.35 s",
            "simulated PHANTOM Premium 1.5",
            "LINK",
            "state Healthy",
            "● alive",
            "RTT p50 1.23 ms",
            "p99 4.56 ms",
            "loss 0.10 %",
            "stale 12.00 ms",
            "pos 123.40 mm",
            "set 125.00 mm",
            "err -1.60 mm",
            "force 42.00 N",
            "gains K1 1.20  K2 0.350  K3 0.0100",
            "tuner window 12:",
            "1.23 N / 3.30 N",
            "status Rendering",
            "cont. 0.88 N",
            "passivity damping",
            "ARMED",
            "● deadman",
            "○ clutch",
            "● enabled",
            "event 12",
            "a  arm/enable",
            "s  stop (also space)",
            "q  quit (also Esc)",
        ] {
            assert_has(text, needle);
        }
        assert!(!text.contains("press a to arm"), "{text}");
    }

    #[test]
    fn typical_view_at_80x24() {
        let text = render_text(&typical(), 80, 24);
        println!("{text}");
        assert_typical(&text);
        // Newest messages shown, the oldest pushed out.
        assert!(
            !text.contains("event 1\n") && !text.contains("event 1 "),
            "{text}"
        );
    }

    #[test]
    fn typical_view_at_120x40_uses_the_space() {
        let text = render_text(&typical(), 120, 40);
        println!("{text}");
        assert_typical(&text);
        // The whole tuner line fits and more messages are listed than at 80×24.
        assert_has(&text, "window 12: switched to K1=1.20 (ISE -38 %)");
        let shown = |t: &str| {
            (1..=12)
                .filter(|i| t.contains(&format!("event {i} ")))
                .count()
        };
        assert!(
            shown(&text) > shown(&render_text(&typical(), 80, 24)),
            "{text}"
        );
    }

    #[test]
    fn unknown_values_show_a_dash_not_zero() {
        for (w, h) in [(80, 24), (120, 40), (40, 10)] {
            let text = render_text(&unknown(), w, h);
            println!("{text}");
            if w >= FULL_MIN_WIDTH {
                for needle in [
                    "t —",
                    "device —",
                    "state —",
                    "○ not seen",
                    "RTT p50 —",
                    "p99 —",
                    "loss —",
                    "stale —",
                    "pos —",
                    "set —",
                    "err —",
                    "force —",
                    "gains K1 —  K2 —  K3 0",
                    "tuner —",
                    "— / —",
                    "status —",
                    "cont. —",
                    "passivity idle",
                    "press a to arm/enable",
                    "(none)",
                    "0 ───",
                ] {
                    assert_has(&text, needle);
                }
            } else {
                assert_has(&text, "— rtt —/— ms loss —");
                assert_has(&text, "pos — set — err —");
                assert_has(&text, "hand — / — —");
            }
            assert!(!text.contains("0.00"), "{text}");
            assert!(!text.contains("NaN") && !text.contains("inf"), "{text}");
        }
    }

    #[test]
    fn narrowest_full_page_keeps_every_flag_and_figure() {
        let view = UiView {
            force_limit_n: 0.0,
            force_continuous_n: -1.0,
            ..typical()
        };
        let text = render_text(&view, FULL_MIN_WIDTH, FULL_MIN_HEIGHT);
        println!("{text}");
        for needle in [
            "RTT p50 1.23 ms",
            "p99 4.56 ms",
            "pos 123.40 mm",
            "set 125.00 mm",
            "ARMED",
            "● deadman  ○ clutch",
            "● enabled",
            "1.23 N / —",
            "cont. —",
            "a  arm/enable",
        ] {
            assert_has(&text, needle);
        }
    }

    #[test]
    fn holding_shows_the_reason_in_red() {
        let view = UiView {
            safety_state: "Holding".into(),
            safety_reason: "StaleCommand".into(),
            enabled: false,
            ..typical()
        };
        for (w, h) in [(80, 24), (120, 40), (30, 8)] {
            let buf = render(&view, w, h);
            let text = buffer_text(&buf);
            assert_has(&text, "HOLDING");
            assert_has(&text, "StaleCommand");
            // The state's cells are on red.
            let row = text.lines().position(|l| l.contains("HOLDING")).unwrap();
            let col = text.lines().nth(row).unwrap().find("HOLDING").unwrap();
            let x = text.lines().nth(row).unwrap()[..col].chars().count() as u16;
            assert_eq!(buf[(x, row as u16)].bg, Color::Red, "{text}");
        }
        let text = render_text(&view, 80, 24);
        assert_has(&text, "press a to arm/enable");
    }

    #[test]
    fn safety_colours() {
        for (state, bg) in [
            ("Armed", Color::Green),
            ("Disarmed", Color::Yellow),
            ("Stopping", Color::Red),
            ("Faulted", Color::Red),
        ] {
            let view = UiView {
                safety_state: state.into(),
                ..typical()
            };
            let buf = render(&view, 80, 24);
            let text = buffer_text(&buf);
            let upper = state.to_uppercase();
            let (row, line) = text
                .lines()
                .enumerate()
                .find(|(_, l)| l.contains(&upper))
                .unwrap();
            let x = line[..line.find(&upper).unwrap()].chars().count() as u16;
            assert_eq!(buf[(x, row as u16)].bg, bg, "{state}\n{text}");
        }
    }

    /// The colour of the hand-force gauge's filled cells.
    fn gauge_fill(view: &UiView) -> Option<Color> {
        let buf = render(view, 80, 24);
        let text = buffer_text(&buf);
        let row = text.lines().position(|l| l.contains(" N / "))? as u16;
        (0..80)
            .map(|x| &buf[(x, row)])
            .find(|c| c.symbol() == "█")
            .map(|c| c.fg)
    }

    #[test]
    fn hand_force_gauge_is_coloured_above_the_continuous_rating() {
        let view = |f: f64| UiView {
            force_hand_n: f,
            ..typical()
        };
        assert_eq!(gauge_fill(&view(0.8)), Some(Color::Green));
        assert_eq!(gauge_fill(&view(-2.0)), Some(Color::Yellow));
        assert_eq!(gauge_fill(&view(3.3)), Some(Color::Red));
        // Far beyond the limit: the gauge is full, not a panic.
        assert_eq!(gauge_fill(&view(1.0e9)), Some(Color::Red));
        // The label keeps the sign.
        assert_has(&render_text(&view(-2.0), 80, 24), "-2.00 N / 3.30 N");
    }

    #[test]
    fn stroke_gauge_marks_position_and_setpoint() {
        let view = UiView {
            robot_pos_m: Some(0.0),
            setpoint_m: Some(0.3),
            ..typical()
        };
        let text = render_text(&view, 80, 24);
        let track = text
            .lines()
            .find(|l| l.contains("0 ●"))
            .unwrap_or_else(|| panic!("no track:\n{text}"));
        assert!(track.contains("┃ 300 mm"), "{track}");
        // Beyond the stroke: clamped to its end.
        let view = UiView {
            robot_pos_m: Some(5.0),
            setpoint_m: Some(-5.0),
            ..typical()
        };
        let text = render_text(&view, 80, 24);
        assert!(text.contains("0 ┃━") && text.contains("● 300 mm"), "{text}");
    }

    #[test]
    fn tiny_and_odd_terminals_do_not_panic() {
        let hostile = UiView {
            t_s: f64::NEG_INFINITY,
            device_name: "\u{1b}[2J\nwide 設備 名".repeat(100),
            link_state: "Weird".into(),
            rtt_p50_ms: Some(-1.0),
            rtt_p99_ms: Some(f64::MAX),
            loss_frac: Some(-3.0),
            stale_ms: Some(f64::MIN_POSITIVE),
            setpoint_m: Some(f64::MAX),
            robot_pos_m: Some(f64::MIN),
            stroke_m: -1.0,
            force_hand_n: f64::NEG_INFINITY,
            force_limit_n: -3.0,
            force_continuous_n: f64::INFINITY,
            force_status: "\t".into(),
            robot_force_n: Some(f64::MAX),
            gains: Some([1.0e-300, -1.0e300, 0.5]),
            tuner: Some(String::new()),
            safety_state: "ÜBERLAST".into(),
            safety_reason: "x".repeat(10_000),
            messages: vec![String::new(); 1000],
            ..UiView::default()
        };
        let sizes = [0u16, 1, 2, 3, 5, 10, 19, 20, 24, 40, 63, 64, 80, 250];
        for (w, h) in [(80, 24), (40, 12)] {
            let text = render_text(&hostile, w, h);
            println!("{text}");
            assert!(!text.contains("NaN") && !text.contains("inf"), "{text}");
        }
        for view in [typical(), unknown(), hostile, UiView::default()] {
            for &w in &sizes {
                for &h in &sizes {
                    let _ = render(&view, w, h);
                }
            }
        }
    }

    #[test]
    fn tiny_terminal_shows_the_safety_state_first() {
        let view = UiView {
            safety_state: "Holding".into(),
            safety_reason: "OperatorStop".into(),
            ..typical()
        };
        let text = render_text(&view, 10, 3);
        println!("{text}");
        assert_eq!(text.lines().next(), Some("HOLDING Op"));
        assert_eq!(text.lines().last(), Some("a arm  s s"));
        assert_eq!(render_text(&view, 1, 1), "H\n");
        let text = render_text(&view, 40, 12);
        println!("{text}");
        assert_has(&text, "HOLDING OperatorStop");
        assert_has(&text, "Healthy rtt 1.23/4.56 ms loss 0.10 %");
        assert_has(&text, "pos 123.40 mm set 125.00 mm err -1.60 mm");
        assert_has(&text, "hand 1.23 N / 3.30 N Rendering");
        assert_has(&text, "event 12");
        assert_has(&text, "a arm  s stop  q quit");
    }

    #[test]
    fn keys_map_to_actions() {
        let press = |code, m| KeyEvent::new(code, m);
        let none = KeyModifiers::NONE;
        let cases = [
            (KeyCode::Char('a'), none, Some(UiAction::Arm)),
            (KeyCode::Char('A'), KeyModifiers::SHIFT, Some(UiAction::Arm)),
            (KeyCode::Char('s'), none, Some(UiAction::Stop)),
            (
                KeyCode::Char('S'),
                KeyModifiers::SHIFT,
                Some(UiAction::Stop),
            ),
            (KeyCode::Char(' '), none, Some(UiAction::Stop)),
            (
                KeyCode::Char('s'),
                KeyModifiers::CONTROL,
                Some(UiAction::Stop),
            ),
            (KeyCode::Char('q'), none, Some(UiAction::Quit)),
            (
                KeyCode::Char('Q'),
                KeyModifiers::SHIFT,
                Some(UiAction::Quit),
            ),
            (KeyCode::Esc, none, Some(UiAction::Quit)),
            (
                KeyCode::Char('c'),
                KeyModifiers::CONTROL,
                Some(UiAction::Quit),
            ),
            (KeyCode::Char('c'), none, None),
            (KeyCode::Char('a'), KeyModifiers::CONTROL, None),
            (KeyCode::Char('a'), KeyModifiers::ALT, None),
            (KeyCode::Char('x'), none, None),
            (KeyCode::Enter, none, None),
        ];
        for (code, m, want) in cases {
            assert_eq!(action_for(press(code, m)), want, "{code:?} {m:?}");
        }
        for kind in [KeyEventKind::Release, KeyEventKind::Repeat] {
            for code in [
                KeyCode::Char('a'),
                KeyCode::Char('s'),
                KeyCode::Char('q'),
                KeyCode::Esc,
            ] {
                let k = KeyEvent::new_with_kind(code, KeyModifiers::NONE, kind);
                assert_eq!(action_for(k), None, "{code:?} {kind:?}");
            }
        }
    }

    #[test]
    fn formatting() {
        assert_eq!(ms(Some(1.234)), "1.23 ms");
        assert_eq!(ms(Some(123.4)), "123.4 ms");
        assert_eq!(ms(Some(f64::NAN)), "—");
        assert_eq!(mm(Some(0.1234)), "123.40 mm");
        assert_eq!(mm_signed(Some(0.0016)), "+1.60 mm");
        assert_eq!(percent(Some(0.5)), "50.00 %");
        assert_eq!(gain(2500.0), "2500");
        assert_eq!(gain(12.345), "12.3");
        assert_eq!(gain(0.01), "0.0100");
        assert_eq!(gain(1.0e-5), "1.00e-5");
        assert_eq!(ms(Some(f64::MAX)), "1.80e308 ms");
        assert_eq!(mm_signed(Some(-2.0e6)), "-2.00e9 mm");
        assert_eq!(mm(Some(f64::MAX)), "—");
        assert_eq!(ratio(f64::NAN, 1.0), 0.0);
        assert_eq!(ratio(1.0, 0.0), 0.0);
        assert_eq!(ratio(f64::INFINITY, 2.0), 1.0);
        assert_eq!(ratio(-1.0, 2.0), 0.0);
        assert_eq!(ratio(1.0, 4.0), 0.25);
        assert_eq!(clean(" a\u{1b}b\nc "), "a b c");
    }

    #[test]
    fn start_without_a_terminal_says_so() {
        // Under `cargo test` stdout is captured or piped; when it is not a terminal, start()
        // must refuse with the message the station prints.
        if std::io::stdout().is_terminal() {
            return;
        }
        let err = TerminalUi::start().unwrap_err();
        assert!(matches!(err, UiError::NotATerminal));
        assert_eq!(
            err.to_string(),
            "the terminal UI needs a terminal; use --headless"
        );
        assert!(!ACTIVE.load(Ordering::SeqCst));
    }
}
