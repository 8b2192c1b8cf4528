//! The libHD backend (`device::hd`) through the real FFI path: the fake libHD of
//! `tests/fake-hd` is built with cargo (once), loaded at run time by [`HdDevice::open`] like
//! the real library, and steered through its `fake_hd_*` exports.
//!
//! The fake's state is process-global (like libHD's), so every case runs inside the one
//! `#[test]` below, in order, each starting from `fake_hd_reset`. Nothing sleeps to
//! synchronise: every wait polls a counter of the fake with a deadline.

// The test calls the fake's C exports, which needs `unsafe` (each block says why).
#![allow(unsafe_code)]
#![allow(clippy::unwrap_used, clippy::panic)]

use std::ffi::{c_char, c_int, c_uint};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use teleop_operator::device::hd::{HD_COMM_ERROR, HD_DEVICE_FAULT, HdConfig, HdDevice};
use teleop_operator::device::{BUTTON_1, BUTTON_2, DeviceError, DeviceLimits, HapticDevice};

/// Upper bound for building the fake library.
const BUILD_TIMEOUT: Duration = Duration::from_secs(300);
/// Upper bound for any wait on the fake's servo thread (1 kHz; generous for a loaded machine).
const WAIT: Duration = Duration::from_secs(10);
/// Poll period of those waits.
const POLL: Duration = Duration::from_millis(1);
/// `HD_ILLEGAL_END` (hdDefines.h).
const HD_ILLEGAL_END: u32 = 0x0401;

/// Variables cargo sets for this test process that describe *this* crate; a nested cargo
/// that inherits them would see a changed environment and rebuild (as in
/// `tests/src/harness/mod.rs`).
fn is_per_crate_cargo_var(k: &str) -> bool {
    const PREFIXES: [&str; 5] = [
        "CARGO_PKG_",
        "CARGO_MANIFEST_",
        "CARGO_BIN_",
        "CARGO_CFG_",
        "CARGO_CRATE_",
    ];
    const EXACT: [&str; 5] = [
        "CARGO_PRIMARY_PACKAGE",
        "CARGO_TARGET_TMPDIR",
        "CARGO_RUSTC_CURRENT_DIR",
        "OUT_DIR",
        "CARGO_SBOM_PATH",
    ];
    PREFIXES.iter().any(|p| k.starts_with(p)) || EXACT.contains(&k)
}

/// The tail of a file, for failure messages.
fn tail(path: &Path, max: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let start = text.len().saturating_sub(max);
    let start = (start..text.len())
        .find(|&i| text.is_char_boundary(i))
        .unwrap_or(text.len());
    text[start..].to_string()
}

/// Builds `teleop-fake-hd` (debug) from the workspace root and returns the library's path.
fn build_fake() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf();
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    std::fs::create_dir_all(tmp).unwrap();
    let out_log = tmp.join("fake-hd-build.stdout");
    let err_log = tmp.join("fake-hd-build.stderr");
    let mut cmd = Command::new(env!("CARGO"));
    for (k, _) in std::env::vars_os() {
        if let Some(k) = k.to_str()
            && is_per_crate_cargo_var(k)
        {
            cmd.env_remove(k);
        }
    }
    let mut child = cmd
        .current_dir(&root)
        .args([
            "build",
            "-p",
            "teleop-fake-hd",
            "--message-format=json-render-diagnostics",
        ])
        .stdin(Stdio::null())
        .stdout(File::create(&out_log).unwrap())
        .stderr(File::create(&err_log).unwrap())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + BUILD_TIMEOUT;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "cargo build -p teleop-fake-hd timed out after {BUILD_TIMEOUT:?}:\n{}",
                tail(&err_log, 4000)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(
        status.success(),
        "cargo build -p teleop-fake-hd failed ({status}):\n{}",
        tail(&err_log, 4000)
    );

    // Cargo says where it put the library; fall back to <target>/debug.
    let lib_name = format!(
        "{}teleop_fake_hd{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    );
    let stdout = std::fs::read_to_string(&out_log).unwrap();
    let from_cargo = stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["reason"] == "compiler-artifact")
        .filter_map(|v| v["filenames"].as_array().cloned())
        .flatten()
        .filter_map(|f| f.as_str().map(PathBuf::from))
        .find(|p| p.file_name().is_some_and(|n| n == lib_name.as_str()));
    let path = from_cargo.unwrap_or_else(|| {
        let target = std::env::var_os("CARGO_TARGET_DIR")
            .map(|d| root.join(d))
            .unwrap_or_else(|| root.join("target"));
        target.join("debug").join(&lib_name)
    });
    assert!(path.is_file(), "{} was not built", path.display());
    path
}

/// `HDErrorInfo` (hdDefines.h), as `hdGetError` returns it.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
struct HdErrorInfo {
    error_code: u32,
    internal_error_code: i32,
    h_hd: u32,
}

/// The fake's test controls (and two of its libHD functions), loaded from the library.
struct Fake {
    path: PathBuf,
    reset: extern "C" fn(),
    set_position: extern "C" fn(f64, f64, f64),
    set_buttons: extern "C" fn(c_uint),
    last_force: unsafe extern "C" fn(*mut f64),
    fail_init: extern "C" fn(c_uint, c_int),
    inject_servo_error: extern "C" fn(c_uint, c_int),
    frames: extern "C" fn() -> u64,
    scheduled: extern "C" fn() -> c_uint,
    scheduler_running: extern "C" fn() -> c_int,
    device_initialized: extern "C" fn() -> c_int,
    force_output: extern "C" fn() -> c_int,
    last_init_name: unsafe extern "C" fn(*mut c_char, usize) -> isize,
    stop_scheduler: extern "C" fn(),
    end_frame: extern "C" fn(c_uint),
    get_error: extern "C" fn() -> HdErrorInfo,
    // Last: the function pointers above are valid while the library is loaded.
    _lib: libloading::Library,
}

impl Fake {
    fn load(path: PathBuf) -> Fake {
        // SAFETY: the fake's initialisers are Rust statics (nothing runs at load).
        let lib = unsafe { libloading::Library::new(&path) }.unwrap();
        /// Copies the symbol `name` of type `T`.
        ///
        /// # Safety
        /// `T` must be the export's signature in `tests/fake-hd/src/lib.rs`.
        unsafe fn sym<T: Copy>(lib: &libloading::Library, name: &str) -> T {
            // SAFETY: forwarded to the caller.
            *unsafe { lib.get::<T>(name) }.unwrap_or_else(|e| panic!("{name}: {e}"))
        }
        // SAFETY: each type is the signature of the export in tests/fake-hd/src/lib.rs.
        unsafe {
            Fake {
                reset: sym(&lib, "fake_hd_reset"),
                set_position: sym(&lib, "fake_hd_set_position"),
                set_buttons: sym(&lib, "fake_hd_set_buttons"),
                last_force: sym(&lib, "fake_hd_last_force"),
                fail_init: sym(&lib, "fake_hd_fail_init"),
                inject_servo_error: sym(&lib, "fake_hd_inject_servo_error"),
                frames: sym(&lib, "fake_hd_frames"),
                scheduled: sym(&lib, "fake_hd_scheduled"),
                scheduler_running: sym(&lib, "fake_hd_scheduler_running"),
                device_initialized: sym(&lib, "fake_hd_device_initialized"),
                force_output: sym(&lib, "fake_hd_force_output"),
                last_init_name: sym(&lib, "fake_hd_last_init_name"),
                stop_scheduler: sym(&lib, "hdStopScheduler"),
                end_frame: sym(&lib, "hdEndFrame"),
                get_error: sym(&lib, "hdGetError"),
                path,
                _lib: lib,
            }
        }
    }

    fn config(&self) -> HdConfig {
        HdConfig {
            library: Some(self.path.clone()),
            ..HdConfig::default()
        }
    }

    fn last_force(&self) -> [f64; 3] {
        let mut f = [f64::NAN; 3];
        // SAFETY: room for the 3 doubles the export writes.
        unsafe { (self.last_force)(f.as_mut_ptr()) };
        f
    }

    fn last_init_name(&self) -> Option<String> {
        let mut buf = [0 as c_char; 128];
        // SAFETY: `buf` has `buf.len()` writable bytes.
        let n = unsafe { (self.last_init_name)(buf.as_mut_ptr(), buf.len()) };
        let n = usize::try_from(n).ok()?;
        let bytes: Vec<u8> = buf[..n.min(buf.len() - 1)]
            .iter()
            .map(|&c| c as u8)
            .collect();
        Some(String::from_utf8(bytes).unwrap())
    }

    /// Polls until `frames()` has advanced by `n` (bounded by [`WAIT`]).
    fn wait_frames(&self, n: u64) {
        let f0 = (self.frames)();
        wait_until(&format!("{n} more servo frames after {f0}"), || {
            (self.frames)() >= f0 + n
        });
    }

    /// Everything the driver set up is torn down.
    fn assert_released(&self, when: &str) {
        assert_eq!(
            (self.scheduler_running)(),
            0,
            "{when}: scheduler still running"
        );
        assert_eq!((self.scheduled)(), 0, "{when}: callbacks still scheduled");
        assert_eq!(
            (self.device_initialized)(),
            0,
            "{when}: device still initialised"
        );
    }
}

/// Polls `cond` every [`POLL`] until it holds; panics after [`WAIT`].
fn wait_until(what: &str, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + WAIT;
    while !cond() {
        assert!(
            Instant::now() < deadline,
            "timed out after {WAIT:?} waiting for {what}"
        );
        std::thread::sleep(POLL);
    }
}

fn assert_close(a: [f64; 3], b: [f64; 3]) {
    assert!(
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9),
        "{a:?} != {b:?}"
    );
}

#[test]
fn libhd_backend_through_the_fake_library() {
    let station = Instant::now();
    let now = || station.elapsed().as_secs_f64();
    missing_library_is_a_library_error();
    library_without_the_symbols_is_a_symbol_error();
    let fake = Fake::load(build_fake());
    fake_error_stack_and_frame_checks(&fake);
    failed_init_is_a_driver_error(&fake);
    open_read_force_and_drop(&fake, &now);
    servo_error_is_reported_by_every_read(&fake, &now);
    stalled_servo_loop_is_stopped(&fake);
    (fake.reset)();
}

/// A library that does not exist: Library error naming the path.
fn missing_library_is_a_library_error() {
    let missing = Path::new(env!("CARGO_TARGET_TMPDIR")).join("no-such-dir/libHD.so");
    let cfg = HdConfig {
        library: Some(missing.clone()),
        ..HdConfig::default()
    };
    match HdDevice::open(&cfg) {
        Err(e @ DeviceError::Library { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains(&missing.display().to_string()), "{msg}");
        }
        other => panic!("expected a Library error, got {other:?}"),
    }
}

/// A library without the HD symbols (the C library): Symbol error, no crash.
fn library_without_the_symbols_is_a_symbol_error() {
    let cfg = HdConfig {
        library: Some(PathBuf::from("libc.so.6")),
        ..HdConfig::default()
    };
    match HdDevice::open(&cfg) {
        Err(DeviceError::Symbol { library, symbol }) => {
            assert_eq!(symbol, "hdInitDevice");
            assert!(library.contains("libc.so.6"), "{library}");
        }
        Err(DeviceError::Library { .. }) => {} // no libc.so.6 under that name here
        other => panic!("expected a Symbol error, got {other:?}"),
    }
}

/// The fake's error stack and frame checks, which the driver relies on.
fn fake_error_stack_and_frame_checks(fake: &Fake) {
    (fake.reset)();
    (fake.end_frame)(1);
    assert_eq!(
        (fake.get_error)().error_code,
        HD_ILLEGAL_END,
        "hdEndFrame without a begin"
    );
    assert_eq!(
        (fake.get_error)().error_code,
        0,
        "the stack is empty again (HD_SUCCESS)"
    );
}

/// hdInitDevice fails: Driver error with the code's name; nothing left behind.
fn failed_init_is_a_driver_error(fake: &Fake) {
    (fake.reset)();
    (fake.fail_init)(HD_COMM_ERROR, -5);
    match HdDevice::open(&fake.config()) {
        Err(DeviceError::Driver {
            call,
            code,
            name,
            internal,
        }) => {
            assert!(call.starts_with("hdInitDevice("), "{call}");
            assert_eq!((code, name, internal), (0x0302, "HD_COMM_ERROR", -5));
        }
        other => panic!("expected a Driver error, got {other:?}"),
    }
    fake.assert_released("after a failed init");
}

/// The happy path: open, read, command forces; drop stops the scheduler, unschedules,
/// disables, and the frames stop.
fn open_read_force_and_drop(fake: &Fake, now: &dyn Fn() -> f64) {
    (fake.reset)();
    (fake.set_position)(12.5, -3.25, 40.0);
    (fake.set_buttons)(BUTTON_1 | BUTTON_2);
    let mut dev = HdDevice::open(&fake.config()).unwrap();
    assert_eq!(
        fake.last_init_name(),
        None,
        "None device name = HD_DEFAULT_DEVICE (NULL)"
    );
    assert_eq!((fake.force_output)(), 1, "HD_FORCE_OUTPUT enabled");
    assert_eq!((fake.scheduled)(), 1);
    assert_eq!((fake.scheduler_running)(), 1);
    assert!(dev.name().contains("HD_DEFAULT_DEVICE"), "{}", dev.name());
    assert_eq!(dev.limits(), DeviceLimits::PHANTOM_PREMIUM_1_5);
    // One device per process: a second open is refused before touching the library.
    assert!(matches!(
        HdDevice::open(&fake.config()),
        Err(DeviceError::AlreadyOpen)
    ));
    assert_eq!((fake.scheduled)(), 1);

    // Three frames: the second began after the change, the third after its reading was stored.
    fake.wait_frames(3);
    let r = dev.read(now()).unwrap();
    assert_eq!(r.pos_mm, [12.5, -3.25, 40.0]);
    assert_eq!(r.buttons, BUTTON_1 | BUTTON_2);

    (fake.set_position)(-100.0, 50.0, 0.125);
    (fake.set_buttons)(0);
    fake.wait_frames(3);
    let r = dev.read(now()).unwrap();
    assert_eq!(r.pos_mm, [-100.0, 50.0, 0.125]);
    assert_eq!(r.buttons, 0);

    // Force: clamped to 7 N, along X.
    dev.command_force([10.0, 0.0, 0.0]).unwrap();
    fake.wait_frames(3);
    assert_close(fake.last_force(), [7.0, 0.0, 0.0]);
    dev.command_force([f64::NAN, -3.0, 0.5]).unwrap();
    fake.wait_frames(3);
    assert_close(fake.last_force(), [0.0, -3.0, 0.5]);
    assert!(dev.read(now()).is_ok());

    // --- Drop stops the scheduler, unschedules, disables; the frames stop.
    drop(dev);
    fake.assert_released("after drop");
    let frames = (fake.frames)();
    // An observation window, not synchronisation: 30 periods of the 1 kHz loop.
    std::thread::sleep(Duration::from_millis(30));
    assert_eq!((fake.frames)(), frames, "frames advanced after drop");
}

/// A servo-time error: the next read reports it (and keeps reporting it).
fn servo_error_is_reported_by_every_read(fake: &Fake, now: &dyn Fn() -> f64) {
    (fake.reset)();
    let cfg = HdConfig {
        device_name: Some("Left PHANToM".to_string()),
        ..fake.config()
    };
    let mut dev = HdDevice::open(&cfg).unwrap();
    assert_eq!(fake.last_init_name().as_deref(), Some("Left PHANToM"));
    fake.wait_frames(3);
    assert!(dev.read(now()).is_ok());
    (fake.inject_servo_error)(HD_DEVICE_FAULT, 17);
    wait_until("the servo callback to end after the fault", || {
        (fake.scheduled)() == 0
    });
    for _ in 0..2 {
        match dev.read(now()) {
            Err(DeviceError::Driver {
                call,
                code,
                name,
                internal,
            }) => {
                assert!(call.contains("servo callback"), "{call}");
                assert_eq!((code, name, internal), (0x0300, "HD_DEVICE_FAULT", 17));
            }
            other => panic!("expected the servo fault, got {other:?}"),
        }
    }
    assert!(matches!(
        dev.command_force([1.0, 0.0, 0.0]),
        Err(DeviceError::Driver { code: 0x0300, .. })
    ));
    drop(dev);
    fake.assert_released("after drop of a faulted device");
}

/// A stalled servo loop (scheduler stopped behind the driver's back): Stopped once the tick
/// counter stood still for more than stale_after_ms of station time.
fn stalled_servo_loop_is_stopped(fake: &Fake) {
    (fake.reset)();
    let cfg = HdConfig {
        stale_after_ms: 50.0,
        ..fake.config()
    };
    let mut dev = HdDevice::open(&cfg).unwrap();
    fake.wait_frames(3);
    (fake.stop_scheduler)();
    assert!(dev.read(100.000).is_ok());
    assert!(dev.read(100.049).is_ok(), "within the bound");
    match dev.read(100.051) {
        Err(DeviceError::Stopped(msg)) => assert!(msg.contains("not ticked"), "{msg}"),
        other => panic!("expected Stopped, got {other:?}"),
    }
    drop(dev);
    fake.assert_released("after drop of a stalled device");
}
