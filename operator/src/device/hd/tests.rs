//! Tests of the libHD driver's pure parts (the cell, faults, staleness, configuration); the
//! driver against a fake libHD is `operator/tests/libhd.rs`.

#![allow(clippy::unwrap_used, clippy::panic)]

use std::ffi::{c_char, c_ulong, c_ushort};

use super::ffi::*;
use super::*;
use std::cell::RefCell;

#[test]
fn error_codes_have_their_header_names() {
    assert_eq!(error_name(0x0000), "HD_SUCCESS");
    assert_eq!(error_name(0x0100), "HD_INVALID_ENUM");
    assert_eq!(error_name(0x0104), "HD_BAD_HANDLE");
    assert_eq!(error_name(0x0201), "HD_EXCEEDED_MAX_FORCE");
    assert_eq!(error_name(0x0300), "HD_DEVICE_FAULT");
    assert_eq!(error_name(0x0302), "HD_COMM_ERROR");
    assert_eq!(error_name(0x0304), "HD_TIMER_ERROR");
    assert_eq!(error_name(0x0401), "HD_ILLEGAL_END");
    assert_eq!(error_name(0x0501), "HD_SCHEDULER_FULL");
    assert_eq!(error_name(0x0600), "HD_INVALID_LICENSE");
    assert_eq!(error_name(0x0305), "unknown HD error");
    assert_eq!(error_name(0xFFFF_FFFF), "unknown HD error");
}

#[test]
fn constants_match_hd_defines() {
    assert_eq!(HD_DEFAULT_SCHEDULER_PRIORITY, 32767);
    assert_eq!(HD_INVALID_HANDLE, u32::MAX);
    assert_eq!(std::mem::size_of::<HdErrorInfo>(), 12);
    assert_eq!(
        std::mem::size_of::<HdSchedulerHandle>(),
        std::mem::size_of::<usize>()
    );
}

#[test]
fn driver_error_names_the_code() {
    let e = driver_error("hdInitDevice(HD_DEFAULT_DEVICE)".into(), HD_COMM_ERROR, -7);
    assert!(matches!(
        e,
        DeviceError::Driver {
            code: 0x0302,
            name: "HD_COMM_ERROR",
            internal: -7,
            ..
        }
    ));
    let msg = e.to_string();
    assert!(
        msg.contains("0x0302") && msg.contains("HD_COMM_ERROR"),
        "{msg}"
    );
}

#[test]
fn fault_word_round_trips() {
    assert_eq!(unpack_fault(0), None);
    for (code, internal) in [
        (HD_COMM_ERROR, -1),
        (HD_DEVICE_FAULT, i32::MAX),
        (1, i32::MIN),
    ] {
        assert_eq!(
            unpack_fault(pack_fault(code, internal)),
            Some((code, internal))
        );
    }
}

#[test]
fn tick_watch_reports_a_stall_longer_than_the_bound() {
    let mut w = TickWatch::new(0.050);
    assert_eq!(w.observe(10, 1.000), Ok(()));
    assert_eq!(w.observe(10, 1.049), Ok(()), "within the bound");
    let stalled = w.observe(10, 1.0501).unwrap_err();
    assert!((stalled - 0.0501).abs() < 1e-9);
    // The loop ticks again: fine from then on, and the clock restarts there.
    assert_eq!(w.observe(11, 2.000), Ok(()));
    assert_eq!(w.observe(11, 2.040), Ok(()));
    assert!(w.observe(11, 2.060).is_err());
}

#[test]
fn tick_watch_starts_at_the_first_read_and_ignores_time_going_back() {
    let mut w = TickWatch::new(0.050);
    assert_eq!(w.observe(0, 5.0), Ok(()));
    assert_eq!(w.observe(0, 4.0), Ok(()));
    assert!(w.observe(0, 5.06).is_err());
    // Any change of the counter counts as progress (also a wrapped counter).
    assert_eq!(w.observe(u64::MAX, 9.0), Ok(()));
}

#[test]
fn seq_cell_returns_whole_stores() {
    let c = SeqCell::new([1u64, 2, 3]);
    assert_eq!(c.try_load(), Some([1, 2, 3]));
    c.store([4, 5, 6]);
    assert_eq!(c.try_load(), Some([4, 5, 6]));
    // A store in progress (odd sequence) is reported, not torn.
    c.seq.fetch_add(1, Ordering::Relaxed);
    assert_eq!(c.try_load(), None);
}

#[test]
fn seq_cell_never_tears_under_a_concurrent_writer() {
    let c = Arc::new(SeqCell::new([0u64; 4]));
    let w = Arc::clone(&c);
    let writer = std::thread::spawn(move || {
        for i in 1..=200_000u64 {
            w.store([i; 4]);
        }
    });
    let mut seen = 0u64;
    while !writer.is_finished() || seen < 200_000 {
        if let Some(words) = c.try_load() {
            assert!(words.iter().all(|&x| x == words[0]), "torn: {words:?}");
            assert!(words[0] >= seen, "went back");
            seen = words[0];
        }
        if writer.is_finished() && c.try_load() == Some([200_000; 4]) {
            break;
        }
    }
    writer.join().unwrap();
}

#[test]
fn config_defaults_and_rejects_unknown_keys() {
    let c: HdConfig = toml::from_str("").unwrap();
    assert_eq!(c, HdConfig::default());
    assert_eq!(c.stale_after_ms, 50.0);
    let c: HdConfig =
        toml::from_str("library = \"/opt/x/libHD.so\"\ndevice_name = \"Left\"").unwrap();
    assert_eq!(
        c.library.as_deref(),
        Some(std::path::Path::new("/opt/x/libHD.so"))
    );
    assert_eq!(c.device_name.as_deref(), Some("Left"));
    assert!(toml::from_str::<HdConfig>("libary = \"x\"").is_err());
    assert!(
        HdConfig {
            stale_after_ms: 0.0,
            ..HdConfig::default()
        }
        .validate()
        .is_err()
    );
    assert!(
        HdConfig {
            stale_after_ms: f64::NAN,
            ..HdConfig::default()
        }
        .validate()
        .is_err()
    );
    let nul = HdConfig {
        device_name: Some("a\0b".into()),
        ..HdConfig::default()
    };
    assert_eq!(nul.validate().unwrap_err().key, "device_name");
}

#[test]
fn a_missing_library_names_every_default_path() {
    // Only meaningful where no libHD is installed (CI, developers' machines).
    if DEFAULT_LIBRARY_PATHS
        .iter()
        .any(|p| std::path::Path::new(p).exists())
    {
        return;
    }
    let cfg = HdConfig::default();
    match load_library(&cfg) {
        Err(DeviceError::Library { looked_for, reason }) => {
            for p in DEFAULT_LIBRARY_PATHS {
                assert!(looked_for.contains(p), "{looked_for}");
                assert!(reason.contains(p), "{reason}");
            }
        }
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => {} // a libHD on the loader path: nothing to check
    }
}

// A mock libHD in this thread: the servo tick against plain Rust functions.
#[derive(Default)]
struct Mock {
    calls: Vec<&'static str>,
    pos: [f64; 3],
    buttons: c_int,
    force: [f64; 3],
    error: u32,
}
thread_local! {
    static MOCK: RefCell<Mock> = RefCell::new(Mock::default());
}
unsafe extern "C" fn m_init(_: *const c_char) -> Hhd {
    0
}
unsafe extern "C" fn m_handle(_: Hhd) {}
unsafe extern "C" fn m_enum(_: HdEnum) {}
unsafe extern "C" fn m_void() {}
unsafe extern "C" fn m_sched(_: HdSchedulerCallback, _: *mut c_void, _: c_ushort) -> c_ulong {
    1
}
unsafe extern "C" fn m_unsched(_: HdSchedulerHandle) {}
unsafe extern "C" fn m_begin(_: Hhd) {
    MOCK.with_borrow_mut(|m| m.calls.push("begin"));
}
unsafe extern "C" fn m_end(_: Hhd) {
    MOCK.with_borrow_mut(|m| m.calls.push("end"));
}
unsafe extern "C" fn m_getd(p: HdEnum, out: *mut f64) {
    assert_eq!(p, HD_CURRENT_POSITION);
    let pos = MOCK.with_borrow_mut(|m| {
        m.calls.push("pos");
        m.pos
    });
    // SAFETY: the tick passes a 3-double buffer.
    unsafe { std::ptr::copy_nonoverlapping(pos.as_ptr(), out, 3) };
}
unsafe extern "C" fn m_geti(p: HdEnum, out: *mut c_int) {
    assert_eq!(p, HD_CURRENT_BUTTONS);
    let b = MOCK.with_borrow_mut(|m| {
        m.calls.push("buttons");
        m.buttons
    });
    // SAFETY: the tick passes one int.
    unsafe { *out = b };
}
unsafe extern "C" fn m_setd(p: HdEnum, f: *const f64) {
    assert_eq!(p, HD_CURRENT_FORCE);
    // SAFETY: the tick passes a 3-double buffer.
    let f = unsafe { [*f, *f.add(1), *f.add(2)] };
    MOCK.with_borrow_mut(|m| {
        m.calls.push("force");
        m.force = f;
    });
}
unsafe extern "C" fn m_err() -> HdErrorInfo {
    MOCK.with_borrow_mut(|m| HdErrorInfo {
        error_code: std::mem::take(&mut m.error),
        internal_error_code: 3,
        h_hd: 0,
    })
}
fn mock_api() -> Api {
    Api {
        init_device: m_init,
        disable_device: m_handle,
        make_current_device: m_handle,
        enable: m_enum,
        start_scheduler: m_void,
        stop_scheduler: m_void,
        schedule_asynchronous: m_sched,
        unschedule: m_unsched,
        begin_frame: m_begin,
        end_frame: m_end,
        get_doublev: m_getd,
        get_integerv: m_geti,
        set_doublev: m_setd,
        get_error: m_err,
    }
}

#[test]
fn servo_tick_reads_writes_and_records_faults() {
    let s = Shared::new(mock_api(), 0, 7.0);
    MOCK.with_borrow_mut(|m| {
        m.pos = [1.0, -2.0, 3.5];
        m.buttons = 2;
    });
    s.force.store([10.0f64, 0.0, 0.0].map(f64::to_bits));
    // SAFETY: `s` is a live Shared.
    let code = unsafe { servo_callback(&s as *const Shared as *mut c_void) };
    assert_eq!(code, HD_CALLBACK_CONTINUE);
    MOCK.with_borrow(|m| {
        assert_eq!(m.calls, ["begin", "pos", "buttons", "force", "end"]);
        assert_eq!(m.force, [7.0, 0.0, 0.0], "clamped on the servo side too");
    });
    assert_eq!(s.ticks.load(Ordering::Acquire), 1);
    let w = s.reading.try_load().unwrap();
    assert_eq!([w[0], w[1], w[2]].map(f64::from_bits), [1.0, -2.0, 3.5]);
    assert_eq!(w[3], 2);

    // A store in progress: the tick renders last tick's force.
    s.force.seq.fetch_add(1, Ordering::Relaxed);
    MOCK.with_borrow_mut(|m| m.force = [0.0; 3]);
    assert_eq!(s.tick(), HD_CALLBACK_CONTINUE);
    MOCK.with_borrow(|m| assert_eq!(m.force, [7.0, 0.0, 0.0]));
    s.force.seq.fetch_add(1, Ordering::Relaxed);

    MOCK.with_borrow_mut(|m| m.error = HD_COMM_ERROR);
    assert_eq!(s.tick(), HD_CALLBACK_DONE);
    assert_eq!(
        s.ticks.load(Ordering::Acquire),
        2,
        "a failed tick is not counted"
    );
    match s.fault_error() {
        Some(DeviceError::Driver {
            code,
            name,
            internal,
            ..
        }) => {
            assert_eq!((code, name, internal), (HD_COMM_ERROR, "HD_COMM_ERROR", 3));
        }
        other => panic!("expected a driver fault, got {other:?}"),
    }
    // The first fault is kept.
    MOCK.with_borrow_mut(|m| m.error = HD_DEVICE_FAULT);
    assert_eq!(s.tick(), HD_CALLBACK_DONE);
    assert!(matches!(
        s.fault_error(),
        Some(DeviceError::Driver {
            code: HD_COMM_ERROR,
            ..
        })
    ));
    // SAFETY: a null user pointer is refused without being dereferenced.
    assert_eq!(
        unsafe { servo_callback(std::ptr::null_mut()) },
        HD_CALLBACK_DONE
    );
}
