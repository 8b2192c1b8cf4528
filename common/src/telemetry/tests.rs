//! Tests of the recordings: writer, reader, crash-cut files, CSV export, recorder thread.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

use serde_json::Value;

use super::reader::read_from;
use super::*;
use crate::msg::{
    Command, Event, EventKind, LinkReport, LinkState, RobotState, SafetyReason, SafetyState,
    Station, SwitchOutcome, TuningReport,
};
use std::sync::atomic::{AtomicU64, Ordering};

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;

/// A fresh path under the temp dir (unique per process and call); removed by `Tmp::drop`.
struct Tmp(PathBuf);

impl Tmp {
    fn new(tag: &str) -> Tmp {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        Tmp(std::env::temp_dir().join(format!("teleop-telemetry-{}-{n}-{tag}", std::process::id())))
    }
}

impl Drop for Tmp {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn state(i: u64) -> RobotState {
    let x = i as f64;
    RobotState {
        seq: i,
        t_ns: i * MS,
        tick: i,
        echo_seq: i.saturating_sub(1),
        echo_sent_ns: 7 * i,
        hold_ns: 1234,
        echo_session_id: 42,
        pos_m: 0.001 * x,
        vel_mps: -0.5 + 1e-4 * x,
        setpoint_pos_m: 0.1,
        force_n: if i.is_multiple_of(7) { 0.0 } else { 12.5 * x },
        force_saturated: i.is_multiple_of(100),
        p1_pa: 1.93e6 + x,
        p2_pa: 3.66e6,
        u_v: 0.25,
        us_v: 0.125,
        ps_pa: 7e6,
        gains: [60.0 + x, 0.5, 1e-3],
        safety: if i.is_multiple_of(2) {
            SafetyState::Armed
        } else {
            SafetyState::Holding
        },
        safety_reason: SafetyReason::None,
        authority_session_id: 42,
    }
}

fn cmd(i: u64) -> Command {
    Command {
        session_id: 42,
        seq: i,
        sent_ns: i * MS + 3,
        setpoint_pos_m: 0.0001 * i as f64,
        setpoint_vel_mps: 0.0,
        deadman: !i.is_multiple_of(3),
        stop_request: false,
        echo_seq: i,
        echo_t_ns: i * MS,
        echo_hold_ns: 10,
    }
}

fn event(i: u64) -> Event {
    Event {
        station: Station::Robot,
        t_ns: i * MS,
        kind: if (i / 250).is_multiple_of(2) {
            EventKind::SafetyTransition {
                from: SafetyState::Armed,
                to: SafetyState::Stopping,
                reason: SafetyReason::LinkLost,
            }
        } else {
            EventKind::Note {
                text: format!("note \"{i}\", with a comma\nand a newline"),
            }
        },
    }
}

fn link(i: u64) -> LinkReport {
    LinkReport {
        station: Station::Robot,
        t_ns: i * MS,
        state: LinkState::Healthy,
        rtt_p50_us: 120.0,
        rtt_p99_us: 300.5,
        rtt_p999_us: 800.0,
        rtt_last_us: 110.0,
        jitter_us: 5.0,
        loss_frac: 0.0,
        stale_ms: 1.0,
        received: i,
        lost: 0,
        decode_errors: 0,
        loop_overruns: 0,
        loop_late_p99_us: 3.0,
        loop_late_max_us: 9.0,
    }
}

/// What the simulated robot station records at tick `i` (1 kHz).
fn tick(rec: &mut Recorder, i: u64) -> Result<(), RecordError> {
    let t = i * MS;
    rec.record(topics::ROBOT_STATE, t, &state(i))?;
    rec.record(topics::OPERATOR_CMD, t, &cmd(i))?;
    if i.is_multiple_of(100) {
        rec.record(topics::ROBOT_LINK, t, &link(i))?;
    }
    if i.is_multiple_of(250) {
        rec.record(topics::ROBOT_EVENTS, t, &event(i))?;
    }
    Ok(())
}

fn of<T: serde::de::DeserializeOwned>(m: &RecordedMessage) -> T {
    serde_json::from_value(m.value.clone()).expect("decodes")
}

#[test]
fn round_trip_of_several_topics() {
    let tmp = Tmp::new("rt.mcap");
    let mut rec = Recorder::create(&tmp.0, "robot", 5).expect("create");
    let n = 1500;
    for i in 0..n {
        tick(&mut rec, i).expect("record");
        rec.poll(i * MS).expect("poll");
    }
    let tuning = TuningReport {
        window: 3,
        t_s: 1.5,
        gains: [60.0, 0.5, 0.001],
        candidate: None,
        real_ise_m2s: 1e-9,
        shadow_ise_m2s: Some(2e-9),
        linear_ise_est_m2s: 0.0,
        outcome: SwitchOutcome::Kept,
        evaluations: 90,
        rejected: 1,
    };
    rec.record(topics::ROBOT_TUNING, n * MS, &tuning)
        .expect("record");
    let stats = rec.finish().expect("finish");
    let expected = 2 * n + n.div_ceil(100) + n.div_ceil(250) + 1;
    assert_eq!(stats.messages, expected);
    assert_eq!(stats.topics, 5);
    assert_eq!(stats.bytes, std::fs::metadata(&tmp.0).expect("size").len());

    let r = read_recording(&tmp.0).expect("read");
    assert!(!r.info.truncated);
    assert_eq!(r.info.stop_reason, None);
    assert_eq!(r.info.skipped, 0);
    assert_eq!(r.info.station.as_deref(), Some("robot"));
    assert_eq!(r.info.start_ns, Some(5));
    assert_eq!(r.info.format_version, Some(FORMAT_VERSION));
    assert_eq!(r.info.schema_version, Some(crate::schema::SCHEMA_VERSION));
    assert_eq!(r.messages.len() as u64, expected);
    assert_eq!(r.info.messages, expected);
    assert!(r.messages.windows(2).all(|w| w[0].t_ns <= w[1].t_ns));
    let mut states = 0;
    let mut cmds = 0;
    let mut events = 0;
    let mut links = 0;
    for m in &r.messages {
        let i = m.t_ns / MS;
        match m.topic.as_str() {
            topics::ROBOT_STATE => {
                assert_eq!(of::<RobotState>(m), state(i));
                states += 1;
            }
            topics::OPERATOR_CMD => {
                assert_eq!(of::<Command>(m), cmd(i));
                cmds += 1;
            }
            topics::ROBOT_LINK => {
                assert_eq!(of::<LinkReport>(m), link(i));
                links += 1;
            }
            topics::ROBOT_EVENTS => {
                assert_eq!(of::<Event>(m), event(i));
                events += 1;
            }
            topics::ROBOT_TUNING => assert_eq!(of::<TuningReport>(m), tuning),
            other => panic!("unexpected topic {other}"),
        }
    }
    assert_eq!((states, cmds, links, events), (n, n, 15, 6));
    // The struct's field order is kept for CSV columns.
    let order = &r.field_order[topics::ROBOT_STATE];
    assert_eq!(&order[..4], ["seq", "t_ns", "tick", "echo_seq"]);
    assert!(order.contains(&"gains[2]".to_owned()));
}

/// A station moves its recorder into a thread of its own.
#[test]
fn recorder_is_send() {
    fn send<T: Send>() {}
    send::<Recorder>();
    send::<RecordError>();
}

#[test]
fn poll_flushes_at_most_every_period() {
    let tmp = Tmp::new("poll.mcap");
    let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
    rec.record(topics::ROBOT_STATE, 0, &state(0))
        .expect("record");
    assert!(!rec.poll(999 * MS).expect("poll"));
    assert!(rec.poll(S).expect("poll"));
    assert!(!rec.poll(S + 1).expect("poll"));
    // Nothing new: no flush even when the period has passed.
    assert!(!rec.poll(3 * S).expect("poll"));
    rec.record(topics::ROBOT_STATE, 3 * S, &state(1))
        .expect("record");
    assert!(!rec.poll(3 * S + 999 * MS).expect("poll"));
    assert!(rec.poll(4 * S).expect("poll"));
    rec.finish().expect("finish");
}

/// Records `n` ticks at 1 kHz, polling every tick, then dies without finishing (no finish,
/// no drop: buffered bytes are lost); returns (ticks read back, tick of the last flush).
fn crash_after(n: u64) -> (u64, u64) {
    let tmp = Tmp::new("crash.mcap");
    let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
    let mut last_flush_tick = None;
    for i in 0..n {
        tick(&mut rec, i).expect("record");
        if rec.poll(i * MS).expect("poll") {
            last_flush_tick = Some(i);
        }
    }
    let last_flush_tick = last_flush_tick.expect("flushed");
    std::mem::forget(rec); // the crash
    let r = read_recording(&tmp.0).expect("read");
    assert!(r.info.truncated);
    assert_eq!(r.info.station.as_deref(), Some("robot"));
    let states: Vec<&RecordedMessage> = r
        .messages
        .iter()
        .filter(|m| m.topic == topics::ROBOT_STATE)
        .collect();
    for (i, m) in states.iter().enumerate() {
        assert_eq!(of::<RobotState>(m), state(i as u64));
    }
    let cmds = r
        .messages
        .iter()
        .filter(|m| m.topic == topics::OPERATOR_CMD);
    assert_eq!(cmds.count(), states.len());
    (states.len() as u64, last_flush_tick)
}

/// A crash loses exactly what came after the last flush: less than one flush period.
#[test]
fn crash_loses_at_most_the_last_flush_period() {
    for n in [1001, 3700, 4000] {
        let (kept, last_flush) = crash_after(n);
        let lost = n - kept;
        eprintln!(
            "crash after {n} ticks (last flush at tick {last_flush}): {kept} kept, {lost} lost \
             = {:.3} s",
            lost as f64 / 1000.0
        );
        assert_eq!(
            kept,
            last_flush + 1,
            "everything up to the last flush, nothing after"
        );
        assert!(lost < 1000, "lost {lost} ms");
    }
}

/// The same records written to memory-like bytes, cut at every offset.
#[test]
fn cut_at_any_offset_reads_a_prefix() {
    let tmp = Tmp::new("cut.mcap");
    let opts = RecorderOptions {
        flush_period_ns: 4 * MS,
        sync: false,
        ..RecorderOptions::default()
    };
    let mut rec = Recorder::create_with(&tmp.0, "operator", 0, opts).expect("create");
    let n = 40;
    for i in 0..n {
        tick(&mut rec, i).expect("record");
        rec.poll(i * MS).expect("poll");
    }
    rec.finish().expect("finish");
    let bytes = std::fs::read(&tmp.0).expect("read");
    let full = read_from(&tmp.0, bytes.as_slice()).expect("full");
    assert!(!full.info.truncated);
    let total = full.messages.len();
    let mut last = 0;
    let mut distinct = HashSet::new();
    for cut in 0..bytes.len() {
        let r = read_from(&tmp.0, &bytes[..cut]).expect("a cut file reads");
        assert!(r.info.truncated, "cut at {cut}");
        assert!(r.info.stop_reason.is_some(), "cut at {cut}");
        let k = r.messages.len();
        assert_eq!(r.messages[..], full.messages[..k], "cut at {cut}");
        assert!(k >= last, "cut at {cut}: {k} < {last}");
        last = k;
        distinct.insert(k);
    }
    // Several chunks were cut through, and the end of the data has everything.
    assert!(distinct.len() > 5, "{distinct:?}");
    assert_eq!(last, total);
    // The same through a real file.
    let cut_file = Tmp::new("cut2.mcap");
    std::fs::write(&cut_file.0, &bytes[..bytes.len() / 2]).expect("write");
    let r = read_recording(&cut_file.0).expect("read");
    assert!(r.info.truncated);
    assert!(!r.messages.is_empty() && r.messages.len() < total);
}

#[test]
fn damaged_bytes_never_panic() {
    let tmp = Tmp::new("dmg.mcap");
    let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
    for i in 0..300 {
        tick(&mut rec, i).expect("record");
        rec.poll(i * 10 * MS).expect("poll");
    }
    rec.finish().expect("finish");
    let bytes = std::fs::read(&tmp.0).expect("read");
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    for _ in 0..2000 {
        let mut b = bytes.clone();
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let at = 8 + (x as usize) % (b.len() - 8);
        b[at] ^= 1u8 << (x >> 61);
        // Damage is reported as truncation (or, in the summary, not at all): no panic.
        let _ = read_from(&tmp.0, b.as_slice()).expect("reads");
    }
}

#[test]
fn not_mcap_is_an_error_and_an_empty_cut_is_not() {
    let tmp = Tmp::new("junk.mcap");
    std::fs::write(&tmp.0, b"hello, world: not an mcap file").expect("write");
    assert!(matches!(
        read_recording(&tmp.0),
        Err(RecordError::NotMcap { .. })
    ));
    std::fs::write(&tmp.0, &mcap::MAGIC[..3]).expect("write");
    let r = read_recording(&tmp.0).expect("read");
    assert!(r.info.truncated && r.messages.is_empty());
    let missing = Tmp::new("missing.mcap");
    match read_recording(&missing.0) {
        Err(RecordError::Io { kind, path, .. }) => {
            assert_eq!(kind, io::ErrorKind::NotFound);
            assert_eq!(path, missing.0);
        }
        other => panic!("{other:?}"),
    }
}

/// A zstd chunk (as Foxglove's tools write by default) is refused, not read as a cut file.
#[test]
fn compressed_chunks_are_unsupported_not_truncated() {
    fn record(out: &mut Vec<u8>, op: u8, body: &[u8]) {
        out.push(op);
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(body);
    }
    fn string(out: &mut Vec<u8>, s: &str) {
        out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        out.extend_from_slice(s.as_bytes());
    }
    let mut header = Vec::new();
    string(&mut header, "");
    string(&mut header, "hand-made");
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&0u64.to_le_bytes()); // message start time
    chunk.extend_from_slice(&0u64.to_le_bytes()); // message end time
    chunk.extend_from_slice(&100u64.to_le_bytes()); // uncompressed size
    chunk.extend_from_slice(&0u32.to_le_bytes()); // uncompressed crc (none)
    string(&mut chunk, "zstd");
    chunk.extend_from_slice(&4u64.to_le_bytes()); // compressed size
    chunk.extend_from_slice(&[0x28, 0xb5, 0x2f, 0xfd]);
    let mut bytes = mcap::MAGIC.to_vec();
    record(&mut bytes, 0x01, &header);
    record(&mut bytes, 0x06, &chunk);
    let path = Path::new("zstd.mcap");
    match read_from(path, bytes.as_slice()) {
        Err(e @ RecordError::Unsupported { .. }) => assert!(e.to_string().contains("zstd")),
        other => panic!("{other:?}"),
    }
    // Without the chunk, the same bytes are a cut file.
    let cut = read_from(path, &bytes[..bytes.len() - chunk.len() - 9]).expect("reads");
    assert!(cut.info.truncated && cut.messages.is_empty());
    assert!(cut.info.stop_reason.is_some());
}

#[test]
fn empty_recording_finishes_and_reads_back() {
    let tmp = Tmp::new("empty.mcap");
    let rec = Recorder::create(&tmp.0, "operator", 77).expect("create");
    let stats = rec.finish().expect("finish");
    assert_eq!((stats.messages, stats.topics), (0, 0));
    assert!(stats.bytes > 0);
    let r = read_recording(&tmp.0).expect("read");
    assert!(!r.info.truncated);
    assert!(r.messages.is_empty());
    assert_eq!(r.info.station.as_deref(), Some("operator"));
    assert_eq!(r.info.start_ns, Some(77));
    let dir = Tmp::new("empty-csv");
    assert!(export_csv(&r, &dir.0).expect("csv").is_empty());
}

#[test]
fn dropped_recorder_still_finishes_the_file() {
    let tmp = Tmp::new("drop.mcap");
    {
        let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
        tick(&mut rec, 0).expect("record");
    }
    let r = read_recording(&tmp.0).expect("read");
    assert!(!r.info.truncated);
    assert_eq!(r.messages.len(), 4);
}

#[test]
fn encode_error_does_not_fail_the_recorder() {
    let tmp = Tmp::new("enc.mcap");
    let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
    let bad: HashMap<(u8, u8), u8> = HashMap::from([((1, 2), 3)]);
    let err = rec.record("/bad", 0, &bad).expect_err("non-string keys");
    assert!(
        matches!(err, RecordError::Encode { ref topic, .. } if topic == "/bad"),
        "{err}"
    );
    assert!(!rec.is_failed());
    rec.record(topics::ROBOT_STATE, 1, &state(1))
        .expect("record");
    let stats = rec.finish().expect("finish");
    assert_eq!((stats.messages, stats.topics), (1, 1));
}

/// `/dev/full` accepts the open and fails every write with ENOSPC.
#[cfg(target_os = "linux")]
#[test]
fn full_disk_is_reported_once_then_failed() {
    let full = Path::new("/dev/full");
    if !full.exists() {
        eprintln!("no /dev/full: skipped");
        return;
    }
    let check_enospc = |e: &RecordError| {
        assert_eq!(e.io_kind(), Some(io::ErrorKind::StorageFull), "{e}");
        assert!(e.to_string().contains("No space left on device"), "{e}");
        assert!(e.to_string().contains("/dev/full"), "{e}");
    };
    // Through poll (or record, whichever writes first).
    let mut rec = Recorder::create(full, "robot", 0).expect("open succeeds");
    let mut first = None;
    for i in 0..2000 {
        if let Err(e) = tick(&mut rec, i).and_then(|()| rec.poll(i * MS).map(drop)) {
            first = Some((i, e));
            break;
        }
    }
    let (i, e) = first.expect("the full disk is reported");
    eprintln!("full disk reported at tick {i}: {e}");
    assert!(i <= 1000, "reported at tick {i}, after the first flush");
    assert!(matches!(e, RecordError::Io { .. }), "{e}");
    check_enospc(&e);
    assert!(rec.is_failed());
    let again = rec
        .record(topics::ROBOT_STATE, 0, &state(0))
        .expect_err("failed");
    assert!(again.is_failed(), "{again}");
    assert_eq!(again.io_kind(), Some(io::ErrorKind::StorageFull));
    assert!(rec.poll(10 * S).expect_err("failed").is_failed());
    assert!(rec.flush(10 * S).expect_err("failed").is_failed());
    assert!(rec.finish().expect_err("failed").is_failed());

    // Through finish, with nothing recorded.
    let rec = Recorder::create(full, "robot", 0).expect("open succeeds");
    let e = rec.finish().expect_err("the full disk is reported");
    check_enospc(&e);
}

#[test]
fn csv_flattens_nested_values_cell_by_cell() {
    let msg = |topic: &str, t_ns: u64, value: Value| RecordedMessage {
        topic: topic.to_owned(),
        t_ns,
        value,
    };
    let rec = Recording {
        info: RecordingInfo::default(),
        messages: vec![
            msg(
                "/robot/state",
                1_500_000_000,
                serde_json::json!({"b": 1, "a": {"x": 2.5, "y": [1, 2]}, "s": "plain"}),
            ),
            msg(
                "/robot/events",
                2_000_000_001,
                serde_json::json!("just text"),
            ),
            msg(
                "/robot/state",
                3_000_000_000,
                serde_json::json!({"a": {"y": [3]}, "n": null, "s": "a,\"b\"\nc", "z": true,
                                   "e": [], "o": {}}),
            ),
        ],
        // As read_recording would give it: document order for the first message.
        field_order: BTreeMap::from([(
            "/robot/state".to_owned(),
            vec!["b".to_owned(), "a.x".to_owned(), "a.y[0]".to_owned()],
        )]),
    };
    let dir = Tmp::new("csv");
    let files = export_csv(&rec, &dir.0).expect("csv");
    assert_eq!(
        files,
        vec![
            dir.0.join("robot_state.csv"),
            dir.0.join("robot_events.csv")
        ]
    );
    let text = std::fs::read_to_string(&files[0]).expect("read");
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    assert_eq!(lines.len(), 4, "{text}");
    // Known order first, then the rest as first seen (Value's map order).
    assert_eq!(lines[0], "t_s,b,a.x,a.y[0],a.y[1],s,e,n,o,z\n");
    assert_eq!(lines[1], "1.500000000,1,2.5,1,2,plain,,,,\n");
    assert_eq!(lines[2], "3.000000000,,,3,,\"a,\"\"b\"\"\n");
    assert_eq!(lines[3], "c\",[],,{},true\n");
    let text = std::fs::read_to_string(&files[1]).expect("read");
    assert_eq!(text, "t_s,value\n2.000000001,just text\n");
}

#[test]
fn csv_of_a_recording_uses_struct_order() {
    let tmp = Tmp::new("csv.mcap");
    let mut rec = Recorder::create(&tmp.0, "robot", 0).expect("create");
    for i in 0..3 {
        tick(&mut rec, i * 250).expect("record");
    }
    let tuning = TuningReport {
        window: 0,
        t_s: 0.5,
        gains: [1.0, 2.0, 3.0],
        candidate: None,
        real_ise_m2s: 0.25,
        shadow_ise_m2s: None,
        linear_ise_est_m2s: 0.0,
        outcome: SwitchOutcome::Kept,
        evaluations: 0,
        rejected: 0,
    };
    rec.record(topics::ROBOT_TUNING, 600 * MS, &tuning)
        .expect("record");
    let with_candidate = TuningReport {
        candidate: Some([4.0, 5.0, 6.0]),
        shadow_ise_m2s: Some(0.125),
        outcome: SwitchOutcome::Switched,
        ..tuning
    };
    rec.record(topics::ROBOT_TUNING, 700 * MS, &with_candidate)
        .expect("record");
    rec.finish().expect("finish");
    let r = read_recording(&tmp.0).expect("read");
    let dir = Tmp::new("csv-out");
    let files = export_csv(&r, &dir.0).expect("csv");
    let names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().expect("name").to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "robot_state.csv",
            "operator_cmd.csv",
            "robot_link.csv",
            "robot_events.csv",
            "robot_tuning.csv"
        ]
    );
    let state_csv = std::fs::read_to_string(dir.0.join("robot_state.csv")).expect("read");
    let header = state_csv.lines().next().expect("header");
    assert!(
        header
            .starts_with("t_s,seq,t_ns,tick,echo_seq,echo_sent_ns,hold_ns,echo_session_id,pos_m,"),
        "{header}"
    );
    assert!(header.contains(",gains[0],gains[1],gains[2],safety,safety_reason,"));
    assert_eq!(state_csv.lines().count(), 4);
    let row1: Vec<&str> = state_csv.lines().nth(2).expect("row").split(',').collect();
    assert_eq!(row1[0], "0.250000000");
    assert_eq!(row1[1], "250");
    let tuning_csv = std::fs::read_to_string(dir.0.join("robot_tuning.csv")).expect("read");
    let lines: Vec<&str> = tuning_csv.lines().collect();
    assert_eq!(
        lines[0],
        "t_s,window,msg.t_s,gains[0],gains[1],gains[2],candidate,real_ise_m2s,shadow_ise_m2s,\
         linear_ise_est_m2s,outcome,evaluations,rejected,candidate[0],candidate[1],candidate[2]"
    );
    assert_eq!(
        lines[1],
        "0.600000000,0,0.5,1.0,2.0,3.0,,0.25,,0.0,Kept,0,0,,,"
    );
    assert_eq!(
        lines[2],
        "0.700000000,0,0.5,1.0,2.0,3.0,,0.25,0.125,0.0,Switched,0,0,4.0,5.0,6.0"
    );
    let events_csv = std::fs::read_to_string(dir.0.join("robot_events.csv")).expect("read");
    assert!(
        events_csv.starts_with(
            "t_s,station,t_ns,kind.SafetyTransition.from,kind.SafetyTransition.to,\
             kind.SafetyTransition.reason,kind.Note.text\n"
        ),
        "{events_csv}"
    );
}
