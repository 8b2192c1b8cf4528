//! Drawing: one screen of a [`UiView`] into a frame, pure (no terminal).

use ratatui::Frame;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Gauge, Paragraph, Wrap};

use super::chart::{CHART_MIN_HEIGHT, CHART_MIN_WIDTH, draw_chart};
use super::format::*;
use super::{FULL_MIN_HEIGHT, FULL_MIN_WIDTH, UNKNOWN, UiView};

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
    if let Some(model) = view.model.as_deref().map(clean).filter(|m| !m.is_empty()) {
        lines.push(Line::from(vec![label("model "), Span::raw(model)]));
    }
    // The chart takes the rows the lines (as wrapped) leave, when there are enough.
    let width = usize::from(inner.width).max(1);
    let text_h: usize = lines.iter().map(|l| wrapped_rows(l, width)).sum();
    let text_h = u16::try_from(text_h).unwrap_or(u16::MAX);
    let spare = inner.height.saturating_sub(text_h);
    if spare > CHART_MIN_HEIGHT && inner.width >= CHART_MIN_WIDTH {
        let [text, _, chart] = Layout::vertical([
            Constraint::Length(text_h),
            Constraint::Length(1),
            Constraint::Min(0),
        ])
        .areas(inner);
        frame.render_widget(Paragraph::new(lines).wrap(Wrap { trim: true }), text);
        draw_chart(frame, chart, &view.chart);
    } else {
        frame.render_widget(Paragraph::new(lines).wrap(Wrap { trim: true }), inner);
    }
}

/// The rows `line` takes when wrapped at word boundaries to `width` columns, as the
/// paragraph wraps it (a word longer than the width is broken).
pub(super) fn wrapped_rows(line: &Line, width: usize) -> usize {
    let text: String = line.spans.iter().map(|s| s.content.as_ref()).collect();
    let (mut rows, mut col) = (1usize, 0usize);
    for word in text.split_whitespace() {
        let w = word.chars().count();
        let need = if col == 0 { w } else { col + 1 + w };
        if need <= width {
            col = need;
        } else if w <= width {
            rows += 1;
            col = w;
        } else {
            // Broken across rows: it starts a row of its own.
            rows += usize::from(col > 0) + (w - 1) / width;
            col = (w - 1) % width + 1;
        }
    }
    rows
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
