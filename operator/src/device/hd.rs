//! The OpenHaptics HD API (libHD) backend of [`HapticDevice`], loaded at run time.
//!
//! Nothing links against libHD: [`HdDevice::open`] loads it with `libloading`, so the operator
//! builds and runs (with the simulated device) on machines without OpenHaptics, and a missing
//! library or symbol is a [`DeviceError`], never a crash.
//!
//! # How it drives the device
//!
//! `open` initialises the device (`hdInitDevice`), enables force output, schedules one
//! asynchronous callback (`servo_callback`) and starts the HD scheduler, checking
//! `hdGetError` after every call. The callback runs on libHD's servo thread at the device's
//! rate (1 kHz): each tick it opens a frame, reads the stylus position and buttons, writes the
//! newest commanded force, closes the frame and checks for an error. The operator thread and
//! the servo thread share only atomics (`Shared`): a sequence-locked cell for the reading
//! (written by the servo thread), one for the force (written by the operator thread), a tick
//! counter and a fault word. The servo side never waits: it takes one look at the force cell
//! and, when the operator thread is halfway through a store, renders the force it rendered
//! last tick.
//!
//! [`HapticDevice::read`] fails with [`DeviceError::Driver`] once the callback recorded a
//! fault, and with [`DeviceError::Stopped`] when the tick counter has not moved for more than
//! [`HdConfig::stale_after_ms`] of *station* time (the `t_s` argument; no OS clock in that
//! check). Drop stops the scheduler, unschedules the callback and disables the device, in that
//! order, before the shared state and the library are released.
//!
//! The HD scheduler is process-wide, so one process opens at most one [`HdDevice`] at a time.
//!
//! # Where the ABI comes from
//!
//! Types, signatures and constants are those of the OpenHaptics 3.x headers `HD/hdDefines.h`,
//! `HD/hdDevice.h` and `HD/hdScheduler.h` (SensAble/3D Systems, "OpenHaptics toolkit", the
//! copies published with public projects, e.g. GitHub `hhmai/PhantomAPI` `include/HD/`):
//! `HHD` = `unsigned int`, `HDenum`/`HDerror` = `unsigned int`, `HDSchedulerHandle` =
//! `unsigned long`, `HDCallbackCode` = `unsigned int`, `HDushort` priority, `HDErrorInfo` =
//! `{ HDerror errorCode; int internalErrorCode; HHD hHD; }` returned by value, and
//! `HDCALLBACK`/`HDAPIENTRY` empty (the C calling convention) on Linux.

// This module is the FFI boundary to libHD: loading the library, calling its C functions and
// being called back from its servo thread cannot be done without `unsafe`. Every unsafe block
// states why it is sound; nothing outside this module needs `unsafe` for the device.
#![allow(unsafe_code)]

use std::ffi::{CString, c_char, c_int, c_uint, c_ulong, c_ushort, c_void};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering, fence};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::{DeviceError, DeviceLimits, DeviceReading, HapticDevice, clamp_force};

// ---------------------------------------------------------------------------------------------
// The C ABI (OpenHaptics 3.x, hdDefines.h / hdDevice.h / hdScheduler.h)
// ---------------------------------------------------------------------------------------------

/// `HHD`: a device handle.
type Hhd = c_uint;
/// `HDenum`: a parameter or capability name.
type HdEnum = c_uint;
/// `HDSchedulerHandle`: a scheduled callback.
type HdSchedulerHandle = c_ulong;
/// `HDCallbackCode`: what a scheduler callback returns.
type HdCallbackCode = c_uint;
/// `HDSchedulerCallback`: `HDCallbackCode (HDCALLBACK *)(void *pUserData)`.
type HdSchedulerCallback = unsafe extern "C" fn(*mut c_void) -> HdCallbackCode;

/// `HDErrorInfo`, returned by value by `hdGetError`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct HdErrorInfo {
    /// `HDerror errorCode`: the `HD_` error code.
    error_code: c_uint,
    /// `int internalErrorCode`: the device's own code.
    internal_error_code: c_int,
    /// `HHD hHD`: the current device when the error occurred.
    h_hd: Hhd,
}

/// `HD_SUCCESS`.
pub const HD_SUCCESS: u32 = 0x0000;
/// `HD_INVALID_HANDLE`: what `hdInitDevice` returns on failure.
pub const HD_INVALID_HANDLE: u32 = 0xFFFF_FFFF;
/// `HD_CALLBACK_DONE`: the scheduler removes the callback.
pub const HD_CALLBACK_DONE: u32 = 0;
/// `HD_CALLBACK_CONTINUE`: the scheduler calls the callback again next tick.
pub const HD_CALLBACK_CONTINUE: u32 = 1;
/// `HD_CURRENT_BUTTONS` (one `HDint`, a mask of `HD_DEVICE_BUTTON_n`).
pub const HD_CURRENT_BUTTONS: u32 = 0x2000;
/// `HD_CURRENT_POSITION` (three `HDdouble`, mm).
pub const HD_CURRENT_POSITION: u32 = 0x2050;
/// `HD_CURRENT_FORCE` (three `HDdouble`, N).
pub const HD_CURRENT_FORCE: u32 = 0x2700;
/// `HD_FORCE_OUTPUT` (capability for `hdEnable`).
pub const HD_FORCE_OUTPUT: u32 = 0x4000;
/// `HD_MAX_SCHEDULER_PRIORITY` (`USHRT_MAX`).
pub const HD_MAX_SCHEDULER_PRIORITY: u16 = u16::MAX;
/// `HD_MIN_SCHEDULER_PRIORITY`.
pub const HD_MIN_SCHEDULER_PRIORITY: u16 = 0;
/// `HD_DEFAULT_SCHEDULER_PRIORITY` = `(MAX + MIN) / 2` = 32767.
pub const HD_DEFAULT_SCHEDULER_PRIORITY: u16 =
    ((HD_MAX_SCHEDULER_PRIORITY as u32 + HD_MIN_SCHEDULER_PRIORITY as u32) / 2) as u16;

/// `HD_INVALID_ENUM` = 0x0100: function error: an unknown parameter or capability name.
pub const HD_INVALID_ENUM: u32 = 0x0100;
/// `HD_INVALID_VALUE` = 0x0101: function error: a value out of range.
pub const HD_INVALID_VALUE: u32 = 0x0101;
/// `HD_INVALID_OPERATION` = 0x0102: function error: not allowed in this state.
pub const HD_INVALID_OPERATION: u32 = 0x0102;
/// `HD_INVALID_INPUT_TYPE` = 0x0103: function error: the parameter does not take this type.
pub const HD_INVALID_INPUT_TYPE: u32 = 0x0103;
/// `HD_BAD_HANDLE` = 0x0104: function error: not a valid device handle.
pub const HD_BAD_HANDLE: u32 = 0x0104;
/// `HD_WARM_MOTORS` = 0x0200: force error: the motors are too warm.
pub const HD_WARM_MOTORS: u32 = 0x0200;
/// `HD_EXCEEDED_MAX_FORCE` = 0x0201: force error: the force exceeded the device's maximum.
pub const HD_EXCEEDED_MAX_FORCE: u32 = 0x0201;
/// `HD_EXCEEDED_MAX_FORCE_IMPULSE` = 0x0202: force error: the force changed faster than allowed.
pub const HD_EXCEEDED_MAX_FORCE_IMPULSE: u32 = 0x0202;
/// `HD_EXCEEDED_MAX_VELOCITY` = 0x0203: force error: the stylus moved faster than allowed.
pub const HD_EXCEEDED_MAX_VELOCITY: u32 = 0x0203;
/// `HD_FORCE_ERROR` = 0x0204: force error: other.
pub const HD_FORCE_ERROR: u32 = 0x0204;
/// `HD_DEVICE_FAULT` = 0x0300: device error: the device failed.
pub const HD_DEVICE_FAULT: u32 = 0x0300;
/// `HD_DEVICE_ALREADY_INITIATED` = 0x0301: device error: already initialised.
pub const HD_DEVICE_ALREADY_INITIATED: u32 = 0x0301;
/// `HD_COMM_ERROR` = 0x0302: device error: communication with the device failed.
pub const HD_COMM_ERROR: u32 = 0x0302;
/// `HD_COMM_CONFIG_ERROR` = 0x0303: device error: the communication is misconfigured.
pub const HD_COMM_CONFIG_ERROR: u32 = 0x0303;
/// `HD_TIMER_ERROR` = 0x0304: device error: the servo timer failed.
pub const HD_TIMER_ERROR: u32 = 0x0304;
/// `HD_ILLEGAL_BEGIN` = 0x0400: frame error: `hdBeginFrame` inside a frame.
pub const HD_ILLEGAL_BEGIN: u32 = 0x0400;
/// `HD_ILLEGAL_END` = 0x0401: frame error: `hdEndFrame` without `hdBeginFrame`.
pub const HD_ILLEGAL_END: u32 = 0x0401;
/// `HD_FRAME_ERROR` = 0x0402: frame error: other.
pub const HD_FRAME_ERROR: u32 = 0x0402;
/// `HD_INVALID_PRIORITY` = 0x0500: scheduler error: priority out of range.
pub const HD_INVALID_PRIORITY: u32 = 0x0500;
/// `HD_SCHEDULER_FULL` = 0x0501: scheduler error: too many callbacks.
pub const HD_SCHEDULER_FULL: u32 = 0x0501;
/// `HD_INVALID_LICENSE` = 0x0600: licensing error.
pub const HD_INVALID_LICENSE: u32 = 0x0600;

/// The `HD_` name of an error code (`"HD_COMM_ERROR"` for 0x0302), or `"unknown HD error"`.
pub fn error_name(code: u32) -> &'static str {
    match code {
        HD_SUCCESS => "HD_SUCCESS",
        HD_INVALID_ENUM => "HD_INVALID_ENUM",
        HD_INVALID_VALUE => "HD_INVALID_VALUE",
        HD_INVALID_OPERATION => "HD_INVALID_OPERATION",
        HD_INVALID_INPUT_TYPE => "HD_INVALID_INPUT_TYPE",
        HD_BAD_HANDLE => "HD_BAD_HANDLE",
        HD_WARM_MOTORS => "HD_WARM_MOTORS",
        HD_EXCEEDED_MAX_FORCE => "HD_EXCEEDED_MAX_FORCE",
        HD_EXCEEDED_MAX_FORCE_IMPULSE => "HD_EXCEEDED_MAX_FORCE_IMPULSE",
        HD_EXCEEDED_MAX_VELOCITY => "HD_EXCEEDED_MAX_VELOCITY",
        HD_FORCE_ERROR => "HD_FORCE_ERROR",
        HD_DEVICE_FAULT => "HD_DEVICE_FAULT",
        HD_DEVICE_ALREADY_INITIATED => "HD_DEVICE_ALREADY_INITIATED",
        HD_COMM_ERROR => "HD_COMM_ERROR",
        HD_COMM_CONFIG_ERROR => "HD_COMM_CONFIG_ERROR",
        HD_TIMER_ERROR => "HD_TIMER_ERROR",
        HD_ILLEGAL_BEGIN => "HD_ILLEGAL_BEGIN",
        HD_ILLEGAL_END => "HD_ILLEGAL_END",
        HD_FRAME_ERROR => "HD_FRAME_ERROR",
        HD_INVALID_PRIORITY => "HD_INVALID_PRIORITY",
        HD_SCHEDULER_FULL => "HD_SCHEDULER_FULL",
        HD_INVALID_LICENSE => "HD_INVALID_LICENSE",
        _ => "unknown HD error",
    }
}

/// Where [`HdDevice::open`] looks for libHD when [`HdConfig::library`] is `None`, in order:
/// the loader's search path (`LD_LIBRARY_PATH`, `ld.so.cache`) under the development and the
/// versioned run-time name of OpenHaptics 3.4 for Linux, then the places its installer and
/// the 3.x developer edition put the library.
pub const DEFAULT_LIBRARY_PATHS: [&str; 6] = [
    "libHD.so",
    "libHD.so.3.4",
    "/usr/lib/libHD.so",
    "/usr/lib64/libHD.so",
    "/opt/OpenHaptics/Developer/lib/libHD.so",
    "/opt/OpenHaptics/lib/libHD.so",
];

/// How long [`HdDevice::open`] waits (wall clock) for the servo loop's first tick.
const FIRST_TICK_TIMEOUT: Duration = Duration::from_secs(2);
/// How many stale entries [`HdDevice::open`] pops off the error stack before it starts.
const MAX_DRAINED_ERRORS: usize = 64;
/// How often `read` retries the reading cell while the servo thread is writing it.
const READ_RETRIES: usize = 64;
/// What the servo callback's errors are attributed to.
const SERVO_CALL: &str = "servo callback (hdBeginFrame, hdGetDoublev(HD_CURRENT_POSITION), \
                          hdGetIntegerv(HD_CURRENT_BUTTONS), hdSetDoublev(HD_CURRENT_FORCE), \
                          hdEndFrame)";

/// The libHD entry points this backend uses, copied out of the loaded library. Valid only as
/// long as the `libloading::Library` they came from is loaded.
#[derive(Debug, Clone, Copy)]
struct Api {
    init_device: unsafe extern "C" fn(*const c_char) -> Hhd,
    disable_device: unsafe extern "C" fn(Hhd),
    make_current_device: unsafe extern "C" fn(Hhd),
    enable: unsafe extern "C" fn(HdEnum),
    start_scheduler: unsafe extern "C" fn(),
    stop_scheduler: unsafe extern "C" fn(),
    schedule_asynchronous:
        unsafe extern "C" fn(HdSchedulerCallback, *mut c_void, c_ushort) -> HdSchedulerHandle,
    unschedule: unsafe extern "C" fn(HdSchedulerHandle),
    begin_frame: unsafe extern "C" fn(Hhd),
    end_frame: unsafe extern "C" fn(Hhd),
    get_doublev: unsafe extern "C" fn(HdEnum, *mut f64),
    get_integerv: unsafe extern "C" fn(HdEnum, *mut c_int),
    set_doublev: unsafe extern "C" fn(HdEnum, *const f64),
    get_error: unsafe extern "C" fn() -> HdErrorInfo,
}

impl Api {
    /// Looks every entry point up in `lib` (named `library` in errors).
    fn load(lib: &libloading::Library, library: &str) -> Result<Api, DeviceError> {
        /// Copies the function pointer `name` of type `T` out of `lib`.
        ///
        /// # Safety
        /// `T` must be the symbol's real type (a C function pointer matching the header).
        unsafe fn sym<T: Copy>(
            lib: &libloading::Library,
            library: &str,
            name: &'static str,
        ) -> Result<T, DeviceError> {
            // SAFETY: the caller guarantees that `T` is the symbol's C signature; the copied
            // pointer is only used while the library stays loaded (see `HdDevice`).
            match unsafe { lib.get::<T>(name) } {
                Ok(s) => Ok(*s),
                Err(_) => Err(DeviceError::Symbol {
                    library: library.to_string(),
                    symbol: name,
                }),
            }
        }
        // SAFETY: each type below is the signature declared in hdDevice.h / hdScheduler.h
        // (see the module docs), with HDenum = unsigned int, HHD = unsigned int,
        // HDSchedulerHandle = unsigned long, HDushort = unsigned short, HDdouble = double,
        // HDint = int and HDErrorInfo a #[repr(C)] mirror of the C struct.
        unsafe {
            Ok(Api {
                init_device: sym(lib, library, "hdInitDevice")?,
                disable_device: sym(lib, library, "hdDisableDevice")?,
                make_current_device: sym(lib, library, "hdMakeCurrentDevice")?,
                enable: sym(lib, library, "hdEnable")?,
                start_scheduler: sym(lib, library, "hdStartScheduler")?,
                stop_scheduler: sym(lib, library, "hdStopScheduler")?,
                schedule_asynchronous: sym(lib, library, "hdScheduleAsynchronous")?,
                unschedule: sym(lib, library, "hdUnschedule")?,
                begin_frame: sym(lib, library, "hdBeginFrame")?,
                end_frame: sym(lib, library, "hdEndFrame")?,
                get_doublev: sym(lib, library, "hdGetDoublev")?,
                get_integerv: sym(lib, library, "hdGetIntegerv")?,
                set_doublev: sym(lib, library, "hdSetDoublev")?,
                get_error: sym(lib, library, "hdGetError")?,
            })
        }
    }

    /// Pops the newest error; `None` when the stack is empty (`HD_SUCCESS`).
    fn pop_error(&self) -> Option<HdErrorInfo> {
        // SAFETY: `hdGetError(void)` takes nothing and returns the struct by value; the
        // library is loaded while `self` is in use.
        let e = unsafe { (self.get_error)() };
        (e.error_code != HD_SUCCESS).then_some(e)
    }

    /// `Err(Driver)` naming `call` when the newest error is not `HD_SUCCESS`.
    fn check(&self, call: impl FnOnce() -> String) -> Result<(), DeviceError> {
        match self.pop_error() {
            None => Ok(()),
            Some(e) => Err(driver_error(call(), e.error_code, e.internal_error_code)),
        }
    }
}

/// A [`DeviceError::Driver`] for `code`.
fn driver_error(call: String, code: u32, internal: i32) -> DeviceError {
    DeviceError::Driver {
        call,
        code,
        name: error_name(code),
        internal,
    }
}

// ---------------------------------------------------------------------------------------------
// Wait-free state shared with the servo thread
// ---------------------------------------------------------------------------------------------

/// `N` 64-bit words behind a sequence lock: one writer, any number of readers, and neither
/// ever waits. A reader takes one look ([`try_load`](Self::try_load)) and gets `None` when the
/// writer was halfway through a store.
#[derive(Debug)]
struct SeqCell<const N: usize> {
    /// Odd while a store is in progress.
    seq: AtomicU64,
    words: [AtomicU64; N],
}

impl<const N: usize> SeqCell<N> {
    fn new(words: [u64; N]) -> Self {
        SeqCell {
            seq: AtomicU64::new(0),
            words: words.map(AtomicU64::new),
        }
    }

    /// Stores `words`. Only one thread may store into a cell.
    fn store(&self, words: [u64; N]) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        // Orders the odd sequence number before the data stores (seqlock writer, Boehm 2012).
        fence(Ordering::Release);
        for (cell, w) in self.words.iter().zip(words) {
            cell.store(w, Ordering::Relaxed);
        }
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The words of one complete store, or `None` if a store was in progress.
    fn try_load(&self) -> Option<[u64; N]> {
        let s1 = self.seq.load(Ordering::Acquire);
        if s1 & 1 == 1 {
            return None;
        }
        let words: [u64; N] = std::array::from_fn(|i| self.words[i].load(Ordering::Relaxed));
        // Orders the data loads before the second sequence load (seqlock reader).
        fence(Ordering::Acquire);
        let s2 = self.seq.load(Ordering::Relaxed);
        (s1 == s2).then_some(words)
    }
}

/// A servo-side fault packed into one word: `code << 32 | internal as u32`; 0 = none
/// (`HD_SUCCESS` is never recorded).
fn pack_fault(code: u32, internal: i32) -> u64 {
    (u64::from(code) << 32) | u64::from(internal as u32)
}

/// `(code, internal)` of a packed fault, `None` for 0.
fn unpack_fault(word: u64) -> Option<(u32, i32)> {
    let code = (word >> 32) as u32;
    (code != HD_SUCCESS).then_some((code, word as u32 as i32))
}

/// What the operator thread and the servo callback share. Only atomics: the callback never
/// blocks on the operator thread.
#[derive(Debug)]
struct Shared {
    api: Api,
    handle: Hhd,
    /// Largest force magnitude the callback renders, N (it clamps again on the servo side).
    max_force_n: f64,
    /// Newest reading: x, y, z in mm as `f64` bits, buttons. Written by the callback.
    reading: SeqCell<4>,
    /// Newest commanded force in N as `f64` bits. Written by the operator thread.
    force: SeqCell<3>,
    /// The force the callback rendered last tick, as `f64` bits. Written and read only by
    /// the callback (its fallback when `force` is mid-store).
    rendered: [AtomicU64; 3],
    /// Completed servo ticks.
    ticks: AtomicU64,
    /// The first fault the callback saw ([`pack_fault`]), 0 while none.
    fault: AtomicU64,
}

impl Shared {
    fn new(api: Api, handle: Hhd, max_force_n: f64) -> Self {
        Shared {
            api,
            handle,
            max_force_n,
            reading: SeqCell::new([0; 4]),
            force: SeqCell::new([0; 3]),
            rendered: [const { AtomicU64::new(0) }; 3],
            ticks: AtomicU64::new(0),
            fault: AtomicU64::new(0),
        }
    }

    /// One servo tick (runs on libHD's servo thread): frame, position, buttons, force, frame
    /// end, error check. Wait-free.
    fn tick(&self) -> HdCallbackCode {
        let api = &self.api;
        let mut pos = [0.0f64; 3];
        let mut buttons: c_int = 0;
        let force = match self.force.try_load() {
            Some(bits) => bits.map(f64::from_bits),
            None => {
                std::array::from_fn(|i| f64::from_bits(self.rendered[i].load(Ordering::Relaxed)))
            }
        };
        let force = clamp_force(force, self.max_force_n);
        // SAFETY: the function pointers come from the library that `HdDevice` keeps loaded
        // until after it stopped the scheduler and unscheduled this callback; the buffers
        // have the sizes the HD API writes or reads for these parameters (3 HDdouble for
        // HD_CURRENT_POSITION and HD_CURRENT_FORCE, 1 HDint for HD_CURRENT_BUTTONS) and
        // live across the calls.
        let err = unsafe {
            (api.begin_frame)(self.handle);
            (api.get_doublev)(HD_CURRENT_POSITION, pos.as_mut_ptr());
            (api.get_integerv)(HD_CURRENT_BUTTONS, &mut buttons);
            (api.set_doublev)(HD_CURRENT_FORCE, force.as_ptr());
            (api.end_frame)(self.handle);
            (api.get_error)()
        };
        if err.error_code != HD_SUCCESS {
            // Keep the first fault: it is the cause, later ones are consequences.
            let _ = self.fault.compare_exchange(
                0,
                pack_fault(err.error_code, err.internal_error_code),
                Ordering::AcqRel,
                Ordering::Acquire,
            );
            return HD_CALLBACK_DONE;
        }
        for (cell, f) in self.rendered.iter().zip(force) {
            cell.store(f.to_bits(), Ordering::Relaxed);
        }
        self.reading.store([
            pos[0].to_bits(),
            pos[1].to_bits(),
            pos[2].to_bits(),
            u64::from(buttons as u32),
        ]);
        self.ticks.fetch_add(1, Ordering::Release);
        HD_CALLBACK_CONTINUE
    }

    /// The recorded servo fault as an error.
    fn fault_error(&self) -> Option<DeviceError> {
        unpack_fault(self.fault.load(Ordering::Acquire))
            .map(|(code, internal)| driver_error(SERVO_CALL.to_string(), code, internal))
    }
}

/// The asynchronous scheduler callback.
///
/// # Safety
/// `user` must point to a live [`Shared`]: `HdDevice` passes `Arc::as_ptr` of the `Arc` it
/// holds until after the scheduler is stopped and the callback unscheduled.
unsafe extern "C" fn servo_callback(user: *mut c_void) -> HdCallbackCode {
    if user.is_null() {
        return HD_CALLBACK_DONE;
    }
    // SAFETY: see the function's contract; `Shared` is only accessed through `&` (atomics).
    let shared = unsafe { &*(user as *const Shared) };
    shared.tick()
}

// ---------------------------------------------------------------------------------------------
// Staleness (pure)
// ---------------------------------------------------------------------------------------------

/// Watches the servo tick counter against station time: the servo loop is stalled when the
/// counter has not moved for more than `bound_s`.
#[derive(Debug, Clone, PartialEq)]
struct TickWatch {
    bound_s: f64,
    last_ticks: u64,
    /// Station time at which `last_ticks` was first seen.
    since_s: Option<f64>,
}

impl TickWatch {
    fn new(bound_s: f64) -> Self {
        TickWatch {
            bound_s,
            last_ticks: 0,
            since_s: None,
        }
    }

    /// Notes `ticks` at station time `t_s`; `Err(stalled_for_s)` when the counter has stood
    /// still for more than the bound. Time running backwards counts as no time.
    fn observe(&mut self, ticks: u64, t_s: f64) -> Result<(), f64> {
        match self.since_s {
            Some(since) if ticks == self.last_ticks => {
                let stalled = t_s - since;
                if stalled > self.bound_s {
                    Err(stalled)
                } else {
                    Ok(())
                }
            }
            _ => {
                self.last_ticks = ticks;
                self.since_s = Some(t_s);
                Ok(())
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The device
// ---------------------------------------------------------------------------------------------

/// Settings of the libHD backend (`[device.hd]`-style TOML table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HdConfig {
    /// libHD to load; `None` tries [`DEFAULT_LIBRARY_PATHS`] in order.
    pub library: Option<PathBuf>,
    /// Device configuration name for `hdInitDevice` (as set up in the OpenHaptics
    /// configuration tool, e.g. `"Default PHANToM"`); `None` = `HD_DEFAULT_DEVICE`.
    pub device_name: Option<String>,
    /// The servo loop counts as stopped when it has not ticked for this many milliseconds of
    /// station time (the loop runs at 1 kHz, so the default 50 ms is 50 missed ticks).
    pub stale_after_ms: f64,
}

impl Default for HdConfig {
    fn default() -> Self {
        HdConfig {
            library: None,
            device_name: None,
            stale_after_ms: 50.0,
        }
    }
}

impl HdConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<(), DeviceError> {
        if !(self.stale_after_ms.is_finite() && self.stale_after_ms > 0.0) {
            return Err(DeviceError::Config(format!(
                "stale_after_ms must be finite and > 0, got {}",
                self.stale_after_ms
            )));
        }
        if let Some(name) = &self.device_name
            && name.contains('\0')
        {
            return Err(DeviceError::Config(
                "device_name must not contain a NUL character".to_string(),
            ));
        }
        Ok(())
    }
}

/// One process may have one [`HdDevice`] open at a time (the HD scheduler is process-wide).
static DEVICE_OPEN: AtomicBool = AtomicBool::new(false);

/// The claim on [`DEVICE_OPEN`]; released on drop.
#[derive(Debug)]
struct ProcessClaim;

impl ProcessClaim {
    fn take() -> Result<ProcessClaim, DeviceError> {
        DEVICE_OPEN
            .compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire)
            .map(|_| ProcessClaim)
            .map_err(|_| {
                DeviceError::Config(
                    "an HD device is already open in this process (the HD scheduler is \
                     process-wide; drop it first)"
                        .to_string(),
                )
            })
    }
}

impl Drop for ProcessClaim {
    fn drop(&mut self) {
        DEVICE_OPEN.store(false, Ordering::Release);
    }
}

/// A PHANTOM (or any OpenHaptics device) driven through libHD.
#[derive(Debug)]
pub struct HdDevice {
    name: String,
    shared: Arc<Shared>,
    watch: TickWatch,
    /// The newest complete reading (returned when the servo thread is mid-store).
    last: DeviceReading,
    /// The callback's handle once scheduled.
    scheduled: Option<HdSchedulerHandle>,
    /// Whether `hdStartScheduler` was called.
    started: bool,
    // Dropped after `Drop::drop` has stopped the servo loop and after `shared` (which holds
    // copies of the library's function pointers): the library stays loaded while any of them
    // can be called.
    _lib: libloading::Library,
    _claim: ProcessClaim,
}

impl HdDevice {
    /// Loads libHD, initialises the device, enables force output and starts the servo loop.
    /// Waits (at most 2 s) for the loop's first tick.
    pub fn open(config: &HdConfig) -> Result<HdDevice, DeviceError> {
        config.validate()?;
        let claim = ProcessClaim::take()?;
        let (lib, library) = load_library(config)?;
        let api = Api::load(&lib, &library)?;

        let c_name = config
            .device_name
            .as_deref()
            .map(CString::new)
            .transpose()
            .map_err(|e| DeviceError::Config(format!("device_name: {e}")))?;
        let shown = match &config.device_name {
            Some(n) => format!("{n:?}"),
            None => "HD_DEFAULT_DEVICE".to_string(),
        };

        // Errors left on the stack by someone else are not ours to report.
        for _ in 0..MAX_DRAINED_ERRORS {
            if api.pop_error().is_none() {
                break;
            }
        }

        let name_ptr = c_name.as_ref().map_or(std::ptr::null(), |c| c.as_ptr());
        // SAFETY: `hdInitDevice(HDstring)` takes a NUL-terminated string or NULL
        // (HD_DEFAULT_DEVICE); `c_name` outlives the call.
        let handle = unsafe { (api.init_device)(name_ptr) };
        let init_call = || format!("hdInitDevice({shown})");
        if let Err(e) = api.check(init_call) {
            if handle != HD_INVALID_HANDLE {
                // SAFETY: a handle hdInitDevice returned, released once.
                unsafe { (api.disable_device)(handle) };
            }
            return Err(e);
        }
        if handle == HD_INVALID_HANDLE {
            return Err(DeviceError::Driver {
                call: init_call(),
                code: HD_SUCCESS,
                name: "HD_INVALID_HANDLE returned without an error",
                internal: 0,
            });
        }

        let max_force_n = DeviceLimits::PHANTOM_PREMIUM_1_5.max_force_n;
        let shared = Arc::new(Shared::new(api, handle, max_force_n));
        let stale_after_s = config.stale_after_ms / 1000.0;
        // From here on, `Drop` undoes whatever was done if a later step fails.
        let mut dev = HdDevice {
            name: format!("OpenHaptics HD device {shown} via {library}"),
            shared,
            watch: TickWatch::new(stale_after_s),
            last: DeviceReading {
                pos_mm: [0.0; 3],
                buttons: 0,
            },
            scheduled: None,
            started: false,
            _lib: lib,
            _claim: claim,
        };

        // SAFETY: `handle` came from hdInitDevice; the library is loaded.
        unsafe { (api.make_current_device)(handle) };
        api.check(|| format!("hdMakeCurrentDevice({handle})"))?;
        // SAFETY: `hdEnable(HDenum)` with a capability from hdDefines.h.
        unsafe { (api.enable)(HD_FORCE_OUTPUT) };
        api.check(|| "hdEnable(HD_FORCE_OUTPUT)".to_string())?;

        let user = Arc::as_ptr(&dev.shared) as *mut c_void;
        // SAFETY: `servo_callback` has the HDSchedulerCallback signature; `user` points to
        // the `Shared` that `dev` keeps alive until `Drop` has stopped the scheduler and
        // unscheduled the callback (the callback only reads through `&`).
        let sched = unsafe {
            (api.schedule_asynchronous)(servo_callback, user, HD_DEFAULT_SCHEDULER_PRIORITY)
        };
        api.check(|| "hdScheduleAsynchronous(servo callback)".to_string())?;
        dev.scheduled = Some(sched);

        dev.started = true;
        // SAFETY: `hdStartScheduler(void)`; the library is loaded.
        unsafe { (api.start_scheduler)() };
        api.check(|| "hdStartScheduler()".to_string())?;

        dev.wait_first_tick()?;
        Ok(dev)
    }

    /// Waits (wall clock, bounded) until the servo callback ticked once or recorded a fault.
    fn wait_first_tick(&mut self) -> Result<(), DeviceError> {
        let t0 = Instant::now();
        loop {
            if let Some(e) = self.shared.fault_error() {
                return Err(e);
            }
            if self.shared.ticks.load(Ordering::Acquire) > 0 {
                return Ok(());
            }
            if t0.elapsed() >= FIRST_TICK_TIMEOUT {
                return Err(DeviceError::Stopped(format!(
                    "the servo loop did not tick within {FIRST_TICK_TIMEOUT:?} of \
                     hdStartScheduler"
                )));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Completed servo ticks so far.
    pub fn ticks(&self) -> u64 {
        self.shared.ticks.load(Ordering::Acquire)
    }
}

impl HapticDevice for HdDevice {
    fn name(&self) -> &str {
        &self.name
    }

    fn limits(&self) -> DeviceLimits {
        DeviceLimits::PHANTOM_PREMIUM_1_5
    }

    fn read(&mut self, t_s: f64) -> Result<DeviceReading, DeviceError> {
        if let Some(e) = self.shared.fault_error() {
            return Err(e);
        }
        let ticks = self.shared.ticks.load(Ordering::Acquire);
        if let Err(stalled_s) = self.watch.observe(ticks, t_s) {
            return Err(DeviceError::Stopped(format!(
                "the servo loop has not ticked for {:.1} ms (bound {:.1} ms, {ticks} ticks so far)",
                stalled_s * 1000.0,
                self.watch.bound_s * 1000.0
            )));
        }
        for _ in 0..READ_RETRIES {
            if let Some(w) = self.shared.reading.try_load() {
                self.last = DeviceReading {
                    pos_mm: [
                        f64::from_bits(w[0]),
                        f64::from_bits(w[1]),
                        f64::from_bits(w[2]),
                    ],
                    buttons: w[3] as u32,
                };
                break;
            }
            std::hint::spin_loop();
        }
        Ok(self.last)
    }

    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), DeviceError> {
        let f = clamp_force(force_n, self.limits().max_force_n);
        self.shared.force.store(f.map(f64::to_bits));
        match self.shared.fault_error() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

impl Drop for HdDevice {
    fn drop(&mut self) {
        let api = self.shared.api;
        // Zero force for any tick that still runs before the scheduler stops.
        self.shared.force.store([0.0f64; 3].map(f64::to_bits));
        // Order (as in the OpenHaptics examples): stop the servo loop, remove the callback,
        // release the device. After hdStopScheduler returns no callback runs any more, so the
        // shared state and the library (dropped after this) are no longer touched.
        if self.started {
            // SAFETY: `hdStopScheduler(void)`; the library is still loaded.
            unsafe { (api.stop_scheduler)() };
        }
        if let Some(h) = self.scheduled.take() {
            // SAFETY: `h` came from hdScheduleAsynchronous (unscheduling a callback that
            // already returned DONE is at worst an error on the stack, drained below).
            unsafe { (api.unschedule)(h) };
        }
        // SAFETY: the handle came from hdInitDevice and is disabled once.
        unsafe { (api.disable_device)(self.shared.handle) };
        for _ in 0..MAX_DRAINED_ERRORS {
            if api.pop_error().is_none() {
                break;
            }
        }
    }
}

/// Loads the configured library, or the first of [`DEFAULT_LIBRARY_PATHS`] that loads.
/// Returns it with the name it was loaded under.
fn load_library(config: &HdConfig) -> Result<(libloading::Library, String), DeviceError> {
    let candidates: Vec<PathBuf> = match &config.library {
        Some(p) => vec![p.clone()],
        None => DEFAULT_LIBRARY_PATHS.iter().map(PathBuf::from).collect(),
    };
    let mut reasons = Vec::new();
    for path in &candidates {
        // SAFETY: loading a shared library runs its initialisers. libHD's (and the test fake's)
        // are sound to run; a library path is operator configuration, trusted like the binary.
        match unsafe { libloading::Library::new(path) } {
            Ok(lib) => return Ok((lib, path.display().to_string())),
            Err(e) => reasons.push(format!("{}: {}", path.display(), error_chain(&e))),
        }
    }
    Err(DeviceError::Library {
        looked_for: candidates
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        reason: reasons.join("; "),
    })
}

/// `e` and its sources, `: `-separated (libloading puts dlerror's text in the source).
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(inner) = src {
        s.push_str(": ");
        s.push_str(&inner.to_string());
        src = inner.source();
    }
    s
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::panic)]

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
        assert!(matches!(nul.validate(), Err(DeviceError::Config(_))));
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
}
