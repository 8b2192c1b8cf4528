//! A robot station's recording (`run --record`) as identification data.
//!
//! The station records the robot state it publishes (`/robot/state`): per loop tick the
//! sensors (x, p1, p2, the spool signal us, the supply pressure, the force) and the valve
//! command applied from them, with the tick's number. Those are the columns of an
//! experiment's CSV ([`super::data`]) but the tank pressure, which is not measured (the plant
//! file's is taken) and the load, which is unknown in operation (0).
//!
//! The publisher sends only the newest state when it wakes late but records the others too,
//! so a recording skips ticks only where the loop's queue to the publisher overflowed (or the
//! recorder's queue did). A replay needs one sampling period throughout: the states are cut at
//! every gap into
//! runs of consecutive ticks, and each run at least `min_duration_s` long becomes one
//! experiment (`<file stem>.run<k>`, its metadata naming the ticks it covers). Shorter runs are
//! left out and counted.

use std::path::Path;

use teleop_common::msg::RobotState;
use teleop_common::telemetry::{self, topics};

use super::data::{DataError, DataRules, ExperimentData};

/// What a recording gave.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingData {
    /// One experiment per run of consecutive ticks long enough to use.
    pub runs: Vec<ExperimentData>,
    /// States read.
    pub states: usize,
    /// Gaps between runs (ticks the publisher skipped).
    pub gaps: usize,
    /// Runs shorter than the rules' `min_duration_s`, left out.
    pub short_runs: usize,
}

/// Reads a robot station's recording; `pt_pa` is the tank pressure (not measured).
pub fn read_recording(
    path: &Path,
    rules: &DataRules,
    pt_pa: f64,
) -> Result<RecordingData, DataError> {
    let refuse = |reason: String| refused(path, reason);
    let mut states = Vec::new();
    let mut unreadable: Option<(usize, String)> = None;
    let mut index = 0usize;
    let info = telemetry::scan_recording(path, |m| {
        if m.topic != topics::ROBOT_STATE {
            return;
        }
        index += 1;
        match serde_json::from_value::<RobotState>(m.value) {
            Ok(s) => states.push(s),
            Err(e) => {
                if unreadable.is_none() {
                    unreadable = Some((index, e.to_string()));
                }
            }
        }
    })
    .map_err(|e| refuse(e.to_string()))?;
    // Before record schema 3 the states had no tick, spool signal or supply pressure (a
    // recording without a version is version 1).
    let schema = info.schema_version.unwrap_or(1);
    if schema < 3 {
        return Err(refuse(format!(
            "written with record schema {schema}: its robot states lack the tick, the spool \
             signal and the supply pressure (schema 3 and later have them)"
        )));
    }
    if info.station.as_deref() != Some("robot") {
        return Err(refuse(format!(
            "recorded by the {:?} station; identification reads the robot station's recording",
            info.station.as_deref().unwrap_or("unnamed")
        )));
    }
    if let Some((i, e)) = unreadable {
        return Err(refuse(format!(
            "robot state {i} on {}: {e}",
            topics::ROBOT_STATE
        )));
    }
    runs_from_states(&states, path, rules, pt_pa)
}

/// Cuts `states` (in recording order) into runs of consecutive ticks, as [`read_recording`].
pub fn runs_from_states(
    states: &[RobotState],
    path: &Path,
    rules: &DataRules,
    pt_pa: f64,
) -> Result<RecordingData, DataError> {
    let refuse = |reason: String| refused(path, reason);
    if states.is_empty() {
        return Err(refuse(format!("no robot state on {}", topics::ROBOT_STATE)));
    }
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording".to_owned());
    let min_ticks = (rules.min_duration_s / rules.dt_s).ceil() as usize;
    let mut runs = Vec::new();
    let (mut gaps, mut short_runs, mut longest) = (0usize, 0usize, 0usize);
    let mut start = 0usize;
    for end in 1..=states.len() {
        let cut = end == states.len() || states[end].tick != states[end - 1].tick + 1;
        if !cut {
            continue;
        }
        if end < states.len() {
            if states[end].tick <= states[end - 1].tick {
                return Err(refuse(format!(
                    "tick {} follows tick {}: the states are not in the loop's order",
                    states[end].tick,
                    states[end - 1].tick
                )));
            }
            gaps += 1;
        }
        let run = &states[start..end];
        longest = longest.max(run.len());
        if run.len() >= min_ticks.max(2) {
            runs.push(experiment(run, &stem, path, runs.len(), rules.dt_s, pt_pa)?);
        } else {
            short_runs += 1;
        }
        start = end;
    }
    if runs.is_empty() {
        return Err(refuse(format!(
            "no run of consecutive ticks lasts {} s (the longest: {} ticks, {:.3} s)",
            rules.min_duration_s,
            longest,
            longest as f64 * rules.dt_s
        )));
    }
    Ok(RecordingData {
        runs,
        states: states.len(),
        gaps,
        short_runs,
    })
}

/// The recording at `path` refused for `reason`.
fn refused(path: &Path, reason: String) -> DataError {
    DataError::Recording {
        path: path.to_owned(),
        reason,
    }
}

/// One run as an experiment, its values checked finite.
fn experiment(
    run: &[RobotState],
    stem: &str,
    path: &Path,
    k: usize,
    dt_s: f64,
    pt_pa: f64,
) -> Result<ExperimentData, DataError> {
    let first = run[0].tick;
    let mut d = ExperimentData {
        name: format!("{stem}.run{k}"),
        path: path.to_owned(),
        dt_s,
        ..ExperimentData::default()
    };
    d.meta.insert("experiment".into(), d.name.clone());
    d.meta.insert("source".into(), "robot recording".into());
    d.meta.insert("dt_s".into(), dt_s.to_string());
    d.meta.insert(
        "ticks".into(),
        format!("{first}..={}", run[run.len() - 1].tick),
    );
    for s in run {
        for (column, v) in [
            ("u_v", s.u_v),
            ("ps_pa", s.ps_pa),
            ("pos_m", s.pos_m),
            ("p1_pa", s.p1_pa),
            ("p2_pa", s.p2_pa),
            ("us_v", s.us_v),
            ("force_n", s.force_n),
        ] {
            if !v.is_finite() {
                return Err(refused(path, format!("tick {}: {column} is {v}", s.tick)));
            }
        }
        d.push(super::data::Sample {
            t_s: (s.tick - first) as f64 * dt_s,
            u_v: s.u_v,
            ps_pa: s.ps_pa,
            pt_pa,
            load_kg: 0.0,
            x_m: s.pos_m,
            p1_pa: s.p1_pa,
            p2_pa: s.p2_pa,
            us_v: s.us_v,
            force_n: s.force_n,
        });
    }
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::msg::{SafetyReason, SafetyState};

    fn state(tick: u64) -> RobotState {
        let x = tick as f64;
        RobotState {
            seq: tick,
            t_ns: tick * 1_000_000 + 17,
            tick,
            echo_seq: 0,
            echo_sent_ns: 0,
            hold_ns: 0,
            echo_session_id: 0,
            pos_m: 0.3 + 1e-4 * x,
            vel_mps: 0.1,
            setpoint_pos_m: 0.3,
            force_n: 0.0,
            force_saturated: false,
            p1_pa: 2e6 + x,
            p2_pa: 3e6 - x,
            u_v: 0.01 * x,
            us_v: 0.005 * x,
            ps_pa: 7e6,
            gains: [200.0, 2.0, 0.1],
            safety: SafetyState::Armed,
            safety_reason: SafetyReason::None,
            authority_session_id: 1,
        }
    }

    fn rules() -> DataRules {
        DataRules {
            min_duration_s: 0.01,
            ..DataRules::default()
        }
    }

    #[test]
    fn runs_are_cut_at_gaps_and_short_ones_left_out() {
        // Ticks 0..30, a gap, 35..40 (too short: 5 ticks < 10), a gap, 50..70.
        let states: Vec<_> = (0..30).chain(35..40).chain(50..70).map(state).collect();
        let path = Path::new("/x/robot.mcap");
        let got = runs_from_states(&states, path, &rules(), 1e5).unwrap();
        assert_eq!((got.states, got.gaps, got.short_runs), (55, 2, 1));
        assert_eq!(got.runs.len(), 2);
        let (a, b) = (&got.runs[0], &got.runs[1]);
        assert_eq!(a.name, "robot.run0");
        assert_eq!(b.name, "robot.run1");
        assert_eq!(a.len(), 30);
        assert_eq!(b.len(), 20);
        assert_eq!(b.meta["ticks"], "50..=69");
        // Time restarts at each run, one period apart; the columns are the state's.
        assert_eq!(b.t_s[3], 3e-3);
        assert_eq!(b.x_m[0], state(50).pos_m);
        assert_eq!(b.u_v[19], state(69).u_v);
        assert_eq!(b.us_v[1], state(51).us_v);
        assert_eq!(b.ps_pa[0], 7e6);
        assert!(b.pt_pa.iter().all(|&p| p == 1e5));
        assert!(b.load_kg.iter().all(|&m| m == 0.0));
        // A run reads back through the CSV like any experiment file.
        let back = super::super::data::parse_csv(&b.to_csv(), path, &rules()).unwrap();
        assert_eq!(back.x_m, b.x_m);
        assert_eq!(back.us_v, b.us_v);
    }

    #[test]
    fn recordings_are_read_from_schema_3_on() {
        use teleop_common::telemetry::{Recorder, RecorderOptions};
        let dir = std::env::temp_dir().join(format!("teleop-recording-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |name: &str, schema_version: Option<u32>, station: &str| {
            let path = dir.join(name);
            let options = RecorderOptions {
                schema_version,
                ..RecorderOptions::default()
            };
            let mut r = Recorder::create_with(&path, station, 0, options).unwrap();
            for k in 0..20 {
                r.record(topics::ROBOT_STATE, k * 1_000_000, &state(k))
                    .unwrap();
            }
            r.finish().unwrap();
            path
        };
        let now = write("now.mcap", Some(3), "robot");
        let got = read_recording(&now, &rules(), 1e5).unwrap();
        assert_eq!((got.states, got.runs.len(), got.runs[0].len()), (20, 1, 20));
        for (name, schema, station, says) in [
            ("old.mcap", Some(2), "robot", "record schema 2"),
            ("unversioned.mcap", None, "robot", "record schema 1"),
            (
                "operator.mcap",
                Some(3),
                "operator",
                "the \"operator\" station",
            ),
        ] {
            let e = read_recording(&write(name, schema, station), &rules(), 1e5)
                .unwrap_err()
                .to_string();
            assert!(e.contains(says), "{name}: {e}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_recordings_are_refused_with_the_reason() {
        let path = Path::new("r.mcap");
        let err = |states: &[RobotState]| {
            runs_from_states(states, path, &rules(), 1e5)
                .unwrap_err()
                .to_string()
        };
        assert!(err(&[]).contains("no robot state"), "{}", err(&[]));
        let short: Vec<_> = (0..5).map(state).collect();
        assert!(
            err(&short).contains("the longest: 5 ticks"),
            "{}",
            err(&short)
        );
        let backwards: Vec<_> = (0..20).chain(10..30).map(state).collect();
        assert!(
            err(&backwards).contains("tick 10 follows tick 19"),
            "{}",
            err(&backwards)
        );
        let mut nan: Vec<_> = (0..20).map(state).collect();
        nan[7].us_v = f64::NAN;
        assert!(err(&nan).contains("tick 7: us_v is NaN"), "{}", err(&nan));
    }
}
