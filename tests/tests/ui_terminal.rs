//! The operator's terminal UI in a real terminal: `teleop-operator` with its UI runs in a
//! tmux session (140×50) on loopback against a robot with the tuner on; the test presses `a`
//! to arm as an operator would, reads the screen with `tmux capture-pane` until the ROBOT
//! panel shows the live chart and the tuner's windows, then quits with `q`.
//!
//! Needs tmux (`.ci/run` installs it). Every wait is bounded; the tmux server has a socket of
//! its own and is killed when the test ends, also on a failure.

use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use teleop_tests::harness::{ARM_TIMEOUT, Station, bins, exclusive, free_port, is_any_link};

/// How long the screen may take to show a judged window: arming, a 2 s window and its
/// search on a loaded 2-core machine, with a wide margin.
const SCREEN_TIMEOUT: Duration = Duration::from_secs(90);
/// Between two reads of the screen while waiting for it to change.
const POLL: Duration = Duration::from_millis(250);

/// A tmux server of the test's own, killed on drop.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn run(&self, args: &[&str]) -> Result<Output, String> {
        // A server of its own (-L), without the user's configuration (-f /dev/null).
        Command::new("tmux")
            .args(["-L", &self.socket, "-f", "/dev/null"])
            .args(args)
            .output()
            .map_err(|e| {
                format!(
                    "running tmux {args:?}: {e} (this test needs tmux; .ci/run installs it, \
                     else `apt-get install tmux`)"
                )
            })
    }

    fn screen(&self) -> Result<String, String> {
        let out = self.run(&["capture-pane", "-p", "-t", "ui"])?;
        if !out.status.success() {
            return Err(format!(
                "capture-pane failed: {}",
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }

    fn alive(&self) -> bool {
        self.run(&["has-session", "-t", "ui"])
            .is_ok_and(|o| o.status.success())
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.run(&["kill-server"]);
    }
}

/// Reads the screen until `done` holds for it, or fails with the last screen.
fn wait_screen(
    tmux: &Tmux,
    timeout: Duration,
    what: &str,
    done: impl Fn(&str) -> bool,
) -> Result<String, String> {
    let deadline = Instant::now() + timeout;
    let mut last = String::new();
    while Instant::now() < deadline {
        last = tmux.screen()?;
        if done(&last) {
            return Ok(last);
        }
        std::thread::sleep(POLL);
    }
    Err(format!(
        "the screen did not show {what} within {timeout:?}; last screen:\n{last}"
    ))
}

/// N of the tuner line's "N of M windows judged".
fn judged_windows(screen: &str) -> Option<u64> {
    let at = screen.find(" windows judged")?;
    let head = &screen[..at];
    let of = head.rfind(" of ")?;
    let digits: String = head[..of]
        .chars()
        .rev()
        .take_while(char::is_ascii_digit)
        .collect();
    digits.chars().rev().collect::<String>().parse().ok()
}

/// The operator's log and the robot's context, for a failure.
fn context(log: &std::path::Path, robot: &Station) -> String {
    let log_text = std::fs::read_to_string(log).unwrap_or_default();
    let tail: String = log_text
        .lines()
        .rev()
        .take(30)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect::<Vec<_>>()
        .join("\n");
    format!("operator log (last lines):\n{tail}\n{}", robot.context())
}

/// Removes the operator's log when the test ends, also on a failure.
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

#[test]
fn the_running_ui_charts_the_robot_and_the_tuners_windows_in_a_real_terminal() {
    let _x = exclusive();
    let b = bins().unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let rig = "ui-term";
    let mut robot = Station::robot("ui-term-robot", rig, &endpoint, &[]).unwrap();
    robot.wait_for(ARM_TIMEOUT, is_any_link).unwrap();

    let tmux = Tmux {
        socket: format!("teleop-ui-{}", std::process::id()),
    };
    let log: PathBuf = std::env::temp_dir().join(format!("teleop-ui-{}.log", std::process::id()));
    let _log_guard = RemoveOnDrop(log.clone());
    let root = b.root.display().to_string();
    // The operator's command as separate arguments: tmux runs it without a shell.
    let mut args: Vec<String> = [
        "new-session",
        "-d",
        "-s",
        "ui",
        "-x",
        "140",
        "-y",
        "50",
        "-c",
        &root,
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    args.extend([
        b.operator.display().to_string(),
        "run".into(),
        "--zenoh".into(),
        "deploy/zenoh/loopback-operator.json5".into(),
        "--connect".into(),
        endpoint.clone(),
        "--rig-name".into(),
        rig.into(),
        "--intent".into(),
        "sine".into(),
        "--duration-s".into(),
        "120".into(),
        "--log-file".into(),
        log.display().to_string(),
    ]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = tmux.run(&args).unwrap();
    assert!(
        out.status.success(),
        "tmux new-session: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A crashed operator's last screen stays readable.
    let _ = tmux.run(&["set-option", "-t", "ui", "remain-on-exit", "on"]);

    // The UI starts disarmed and says how to arm.
    wait_screen(&tmux, ARM_TIMEOUT, "the arm hint", |s| {
        s.contains("press a to arm")
    })
    .unwrap_or_else(|e| panic!("{e}\n{}", context(&log, &robot)));
    tmux.run(&["send-keys", "-t", "ui", "a"]).unwrap();

    // The robot arms on the scripted deadman press, tracks the sine, and the tuner judges
    // windows: the tuner line and the chart's strip show them.
    let screen = wait_screen(&tmux, SCREEN_TIMEOUT, "a judged window", |s| {
        judged_windows(s).is_some_and(|n| n >= 1) && s.contains("last: window")
    })
    .unwrap_or_else(|e| panic!("{e}\n{}", context(&log, &robot)));
    println!("{screen}");
    assert!(screen.contains("ARMED"), "{screen}");
    assert!(screen.contains("last 10 s"), "no chart:\n{screen}");
    assert!(
        screen.contains("-10 s") && screen.contains("now"),
        "{screen}"
    );
    let strip = screen
        .lines()
        .find(|l| l.contains(" win "))
        .unwrap_or_else(|| panic!("no windows' strip:\n{screen}"));
    assert!(
        strip.contains('▆') || strip.contains('█'),
        "no judged window on the strip: {strip}\n{screen}"
    );
    // The traces: braille dots in the chart.
    assert!(
        screen
            .chars()
            .any(|c| ('\u{2801}'..='\u{28ff}').contains(&c)),
        "{screen}"
    );

    tmux.run(&["send-keys", "-t", "ui", "q"]).unwrap();
    // With remain-on-exit the pane stays, dead, once the operator has quit.
    let deadline = Instant::now() + Duration::from_secs(15);
    let quit = || {
        tmux.run(&["display-message", "-p", "-t", "ui", "#{pane_dead}"])
            .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "1")
    };
    while !quit() && tmux.alive() && Instant::now() < deadline {
        std::thread::sleep(POLL);
    }
    assert!(
        quit() || !tmux.alive(),
        "the operator did not quit on q\n{}",
        context(&log, &robot)
    );
    robot.terminate().unwrap();
}
