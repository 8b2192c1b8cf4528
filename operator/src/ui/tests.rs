//! Tests of the UI: formatting, drawing at every size, keys.

use std::io::IsTerminal;
use std::sync::atomic::Ordering;

use ratatui::Terminal;
use ratatui::style::Color;

use super::draw::*;
use super::format::*;
use super::terminal::*;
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
        model: Some("v3 re-identifying, kept, update 9: kv 5.1e1".into()),
        chart: ChartView::default(),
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
        "model v3 re-identifying",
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
        model: Some("\u{1b}[2J".into()),
        safety_state: "ÜBERLAST".into(),
        safety_reason: "x".repeat(10_000),
        messages: vec![String::new(); 1000],
        chart: ChartView {
            points: vec![
                [f64::NAN, 0.1, 0.1],
                [1.0, f64::INFINITY, 0.0],
                [2.0, f64::MAX, f64::MIN],
                [3.0, 0.5, 0.5],
                [-1.0e300, 0.5, 0.5],
            ],
            windows: vec![ChartWindow {
                t0_s: f64::INFINITY,
                t_s: f64::NEG_INFINITY,
                kind: WindowKind::Switched,
            }],
        },
        ..UiView::default()
    };
    let sizes = [0u16, 1, 2, 3, 5, 10, 19, 20, 24, 40, 63, 64, 80, 250];
    for (w, h) in [(80, 24), (40, 12)] {
        let text = render_text(&hostile, w, h);
        println!("{text}");
        assert!(!text.contains("NaN") && !text.contains("inf"), "{text}");
    }
    for view in [typical(), charted(), unknown(), hostile, UiView::default()] {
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

/// The typical view with 12 s of a 0.5 Hz sine (position lagging 40 ms) and the tuner's
/// windows: judged, switched, skipped, rolled back.
fn charted() -> UiView {
    let points = (0..=600)
        .map(|k| {
            let t = 100.0 + k as f64 * 0.02;
            let sp = 0.15 + 0.05 * (std::f64::consts::PI * t).sin();
            let pos = 0.15 + 0.05 * (std::f64::consts::PI * (t - 0.04)).sin();
            [t, sp, pos]
        })
        .collect();
    let kinds = [
        WindowKind::Judged,
        WindowKind::Switched,
        WindowKind::Skipped,
        WindowKind::RolledBack,
        WindowKind::Judged,
    ];
    let windows = kinds
        .iter()
        .enumerate()
        .map(|(i, &kind)| ChartWindow {
            t0_s: 102.0 + 2.0 * i as f64,
            t_s: 104.0 + 2.0 * i as f64,
            kind,
        })
        .collect();
    UiView {
        tuner: Some("searching window 57: best shadow ISE 1.23e-5 m²s, 480 of 1200 evaluations; last: window 56 switched".into()),
        chart: ChartView { points, windows },
        ..typical()
    }
}

#[test]
fn a_tall_robot_panel_charts_the_last_ten_seconds_and_the_tuners_windows() {
    let buf = render(&charted(), 120, 50);
    let text = buffer_text(&buf);
    println!("{text}");
    assert_has(&text, "last 10 s");
    assert_has(&text, "-10 s");
    assert_has(&text, "now");
    assert_has(&text, "searching window 57");
    // The strip: every kind of window appears, in time order.
    let strip = text
        .lines()
        .find(|l| l.contains(" win "))
        .expect("the windows' strip");
    let order: Vec<char> =
        strip
            .chars()
            .filter(|c| "▆█▂".contains(*c))
            .fold(Vec::new(), |mut v, c| {
                if v.last() != Some(&c) {
                    v.push(c);
                }
                v
            });
    assert_eq!(order, vec!['▆', '█', '▂', '█', '▆'], "{strip}");
    // Braille dots of the traces are drawn in the setpoint's and the position's colours.
    let colours: std::collections::HashSet<Color> = buf
        .content()
        .iter()
        .filter(|c| {
            c.symbol()
                .chars()
                .any(|ch| ('\u{2801}'..='\u{28ff}').contains(&ch))
        })
        .map(|c| c.fg)
        .collect();
    assert!(colours.contains(&Color::Cyan), "{colours:?}");
    assert!(colours.contains(&Color::White), "{colours:?}");
    assert!(colours.contains(&Color::Yellow), "{colours:?}");
    // At 80x24 there is no room: the panel keeps its lines and draws no chart.
    let small = render_text(&charted(), 80, 24);
    assert!(!small.contains("last 10 s"), "{small}");
}

#[test]
fn wrapped_rows_counts_word_wrapping() {
    use ratatui::text::Line;
    assert_eq!(wrapped_rows(&Line::from("abc def"), 7), 1);
    assert_eq!(wrapped_rows(&Line::from("abc def"), 6), 2);
    // Character wrapping would fit "aaaa bbbb cc" in 2 rows of 6; words need 3.
    assert_eq!(wrapped_rows(&Line::from("aaaa bbbb cc"), 6), 3);
    assert_eq!(wrapped_rows(&Line::from("aaaaa bbbbb c"), 6), 3);
    assert_eq!(wrapped_rows(&Line::from("x".repeat(13)), 6), 3);
    assert_eq!(wrapped_rows(&Line::from(""), 6), 1);
}
