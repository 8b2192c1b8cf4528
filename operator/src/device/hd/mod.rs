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
//! Files: `ffi` (libHD's types, constants and entry points, loaded by name), `cell` (the
//! wait-free sequence-locked cell the two threads share), this file (the device, the servo
//! callback and the staleness check).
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

use std::ffi::{CString, c_int, c_void};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, positive};

use super::{DeviceError, DeviceLimits, DeviceReading, HapticDevice, clamp_force};

mod cell;
mod ffi;
#[cfg(test)]
mod tests;

use self::cell::SeqCell;
pub use self::ffi::*;
use self::ffi::{Api, HdCallbackCode, HdSchedulerHandle, Hhd, driver_error};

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

impl Validate for HdConfig {
    /// Checks the values.
    fn validate(&self) -> Result<(), Invalid> {
        positive("stale_after_ms", self.stale_after_ms)?;
        if let Some(name) = &self.device_name
            && name.contains('\0')
        {
            return Err(Invalid::new(
                "device_name",
                "must not contain a NUL character",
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
            .map_err(|_| DeviceError::AlreadyOpen)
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
        config.validate().map_err(DeviceError::Config)?;
        let claim = ProcessClaim::take()?;
        let (lib, library) = load_library(config)?;
        let api = Api::load(&lib, &library)?;

        let c_name = config
            .device_name
            .as_deref()
            .map(CString::new)
            .transpose()
            .map_err(|e| DeviceError::Config(Invalid::new("device_name", e.to_string())))?;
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
