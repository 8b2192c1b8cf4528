//! `teleop-fake-hd`: a fake OpenHaptics HD API (libHD) for testing the operator's libHD
//! backend (`teleop_operator::device::hd`) without a device or the OpenHaptics SDK.
//!
//! Built as a `cdylib` (`libteleop_fake_hd.so`), it exports the libHD functions that backend
//! uses, with the C signatures of OpenHaptics 3.x `HD/hdDevice.h` and `HD/hdScheduler.h`, and
//! behaves like one device on the stack of a real libHD:
//!
//! - `hdInitDevice` hands out a device handle (one device at a time; a second init fails with
//!   `HD_DEVICE_ALREADY_INITIATED`) and makes it current; `hdDisableDevice` releases it;
//! - `hdStartScheduler` starts a servo thread that calls every scheduled callback at ~1 kHz,
//!   highest priority first, until `hdStopScheduler` (which joins it) or `hdUnschedule`; a
//!   callback returning `HD_CALLBACK_DONE` is removed. `hdUnschedule` waits for a tick in
//!   progress, so once it returns the callback never runs again;
//! - frames are checked: `hdBeginFrame` inside a frame is `HD_ILLEGAL_BEGIN`, `hdEndFrame`
//!   without a begin is `HD_ILLEGAL_END`, reading or writing current state outside a frame is
//!   `HD_INVALID_OPERATION`, a tick that leaves a frame open is `HD_FRAME_ERROR`; a force
//!   above the nominal 8.5 N is refused with `HD_EXCEEDED_MAX_FORCE`; the force of a frame is
//!   zero unless set in it, and is rendered (see `fake_hd_last_force`) at `hdEndFrame` only
//!   while `HD_FORCE_OUTPUT` is enabled;
//! - errors go on a stack; `hdGetError` pops the newest, or returns `HD_SUCCESS`.
//!
//! Tests steer it through the `fake_hd_*` exports (position, buttons, injected init and servo
//! errors, counters). All state is process-global, as libHD's is: tests that use it must run
//! one at a time and call `fake_hd_reset` first.
//!
//! One file, over 600 lines: every exported C symbol works on the one fake device state, and
//! the exports together are the libHD surface the backend links against.

// This crate is a C-ABI shared library: its exports must be `#[unsafe(no_mangle)]` and the
// ones taking pointers are `unsafe extern "C" fn`s that write through them. Each unsafe block
// says why it is sound.
#![allow(unsafe_code)]
// The exported names and the `HDErrorInfo` fields are libHD's.
#![allow(non_snake_case)]

use std::cell::Cell;
use std::ffi::{CStr, c_char, c_int, c_uint, c_ulong, c_ushort, c_void};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// `HHD`.
type Hhd = c_uint;
/// `HDSchedulerHandle`.
type HdSchedulerHandle = c_ulong;
/// `HDSchedulerCallback`.
type HdSchedulerCallback = unsafe extern "C" fn(*mut c_void) -> c_uint;

/// `HDErrorInfo` as in `HD/hdDefines.h`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct HDErrorInfo {
    /// The `HD_` error code.
    pub errorCode: c_uint,
    /// The device's internal code.
    pub internalErrorCode: c_int,
    /// The current device when the error occurred.
    pub hHD: Hhd,
}

// Constants of OpenHaptics 3.x `HD/hdDefines.h` / `HD/hdScheduler.h`.
const HD_SUCCESS: c_uint = 0x0000;
const HD_INVALID_ENUM: c_uint = 0x0100;
const HD_INVALID_VALUE: c_uint = 0x0101;
const HD_INVALID_OPERATION: c_uint = 0x0102;
const HD_BAD_HANDLE: c_uint = 0x0104;
const HD_EXCEEDED_MAX_FORCE: c_uint = 0x0201;
const HD_DEVICE_ALREADY_INITIATED: c_uint = 0x0301;
const HD_ILLEGAL_BEGIN: c_uint = 0x0400;
const HD_ILLEGAL_END: c_uint = 0x0401;
const HD_FRAME_ERROR: c_uint = 0x0402;
const HD_SCHEDULER_FULL: c_uint = 0x0501;
const HD_INVALID_HANDLE: Hhd = 0xFFFF_FFFF;
const HD_CALLBACK_CONTINUE: c_uint = 1;
const HD_CURRENT_BUTTONS: c_uint = 0x2000;
const HD_CURRENT_POSITION: c_uint = 0x2050;
const HD_CURRENT_FORCE: c_uint = 0x2700;
const HD_FORCE_OUTPUT: c_uint = 0x4000;
/// `HD_MAX_FORCE_CLAMPING` .. `HD_ONE_FRAME_LIMIT`: accepted by `hdEnable`, no effect here.
const OTHER_CAPS: std::ops::RangeInclusive<c_uint> = 0x4001..=0x4004;

/// Nominal maximum force of a PHANTOM Premium 1.5, N; more is refused.
const NOMINAL_MAX_FORCE_N: f64 = 8.5;
/// Servo period (1 kHz).
const SERVO_PERIOD: Duration = Duration::from_millis(1);
/// How many callbacks may be scheduled at once.
const MAX_CALLBACKS: usize = 32;
/// How many errors the stack keeps (the oldest are dropped).
const MAX_ERRORS: usize = 256;

/// A scheduled callback.
#[derive(Debug, Clone, Copy)]
struct Entry {
    handle: HdSchedulerHandle,
    cb: HdSchedulerCallback,
    /// `pUserData` (an address: raw pointers are not `Send`).
    data: usize,
    priority: c_ushort,
}

#[derive(Debug)]
struct State {
    /// The initialised device.
    device: Option<Hhd>,
    current: Hhd,
    next_handle: Hhd,
    force_output: bool,
    fail_init: Option<(c_uint, c_int)>,
    servo_error: Option<(c_uint, c_int)>,
    errors: Vec<HDErrorInfo>,
    in_frame: bool,
    position: [f64; 3],
    buttons: c_int,
    frame_force: [f64; 3],
    last_force: [f64; 3],
    callbacks: Vec<Entry>,
    next_sched: HdSchedulerHandle,
    /// The name passed to the last `hdInitDevice` (`None` = `HD_DEFAULT_DEVICE`).
    last_init_name: Option<String>,
}

impl State {
    const fn new() -> State {
        State {
            device: None,
            current: HD_INVALID_HANDLE,
            next_handle: 1,
            force_output: false,
            fail_init: None,
            servo_error: None,
            errors: Vec::new(),
            in_frame: false,
            position: [0.0; 3],
            buttons: 0,
            frame_force: [0.0; 3],
            last_force: [0.0; 3],
            callbacks: Vec::new(),
            next_sched: 1,
            last_init_name: None,
        }
    }

    fn push_error(&mut self, code: c_uint, internal: c_int) {
        if self.errors.len() == MAX_ERRORS {
            self.errors.remove(0);
        }
        self.errors.push(HDErrorInfo {
            errorCode: code,
            internalErrorCode: internal,
            hHD: self.current,
        });
    }

    /// The device is initialised and `h` is it; else pushes `HD_BAD_HANDLE`.
    fn check_handle(&mut self, h: Hhd) -> bool {
        if self.device == Some(h) {
            true
        } else {
            self.push_error(HD_BAD_HANDLE, 0);
            false
        }
    }

    /// A frame is open; else pushes `HD_INVALID_OPERATION`.
    fn check_in_frame(&mut self) -> bool {
        if self.in_frame {
            true
        } else {
            self.push_error(HD_INVALID_OPERATION, 0);
            false
        }
    }
}

static STATE: Mutex<State> = Mutex::new(State::new());
/// Frames ended (`hdEndFrame` inside a frame) since the last reset.
static FRAMES: AtomicU64 = AtomicU64::new(0);
/// The servo thread runs while this is set.
static RUNNING: AtomicBool = AtomicBool::new(false);
static THREAD: Mutex<Option<JoinHandle<()>>> = Mutex::new(None);
/// Held by the servo thread for the duration of one tick's callbacks.
static TICK: Mutex<()> = Mutex::new(());

thread_local! {
    /// Set on the servo thread (where `hdUnschedule`/`hdStopScheduler` must not wait for it).
    static IN_SERVO: Cell<bool> = const { Cell::new(false) };
}

/// Locks `m`, ignoring poisoning (the fake keeps working after a panicking test).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

fn state() -> MutexGuard<'static, State> {
    lock(&STATE)
}

fn servo_loop() {
    IN_SERVO.set(true);
    let mut next = Instant::now();
    while RUNNING.load(Ordering::Acquire) {
        {
            let _tick = lock(&TICK);
            let snapshot: Vec<Entry> = state().callbacks.clone();
            for e in snapshot {
                // Unscheduled by an earlier callback of this tick?
                if !state().callbacks.iter().any(|c| c.handle == e.handle) {
                    continue;
                }
                // SAFETY: the callback and its user data were handed to hdScheduleAsynchronous;
                // its owner keeps both valid until it unschedules it or stops the scheduler,
                // and both of those wait for this tick to end.
                let code = unsafe { (e.cb)(e.data as *mut c_void) };
                if code != HD_CALLBACK_CONTINUE {
                    state().callbacks.retain(|c| c.handle != e.handle);
                }
            }
            let mut s = state();
            if s.in_frame {
                s.in_frame = false;
                s.push_error(HD_FRAME_ERROR, 0);
            }
        }
        next += SERVO_PERIOD;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > 10 * SERVO_PERIOD {
            next = now; // fell far behind (a loaded machine): do not burst to catch up
        }
    }
}

fn stop_scheduler() {
    RUNNING.store(false, Ordering::Release);
    if IN_SERVO.get() {
        return; // the loop ends after this tick; the next start joins it
    }
    let handle = lock(&THREAD).take();
    if let Some(h) = handle {
        let _ = h.join();
    }
}

// ---------------------------------------------------------------------------------------------
// libHD: hdDevice.h
// ---------------------------------------------------------------------------------------------

/// `HHD hdInitDevice(HDstring pConfigName)`.
///
/// # Safety
/// `name` is NULL (`HD_DEFAULT_DEVICE`) or a NUL-terminated string.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hdInitDevice(name: *const c_char) -> Hhd {
    let name = if name.is_null() {
        None
    } else {
        // SAFETY: the caller passes a NUL-terminated string.
        Some(
            unsafe { CStr::from_ptr(name) }
                .to_string_lossy()
                .into_owned(),
        )
    };
    let mut s = state();
    s.last_init_name = name;
    if let Some((code, internal)) = s.fail_init.take() {
        s.push_error(code, internal);
        return HD_INVALID_HANDLE;
    }
    if s.device.is_some() {
        s.push_error(HD_DEVICE_ALREADY_INITIATED, 0);
        return HD_INVALID_HANDLE;
    }
    let h = s.next_handle;
    s.next_handle = s.next_handle.wrapping_add(1);
    s.device = Some(h);
    s.current = h;
    s.force_output = false;
    h
}

/// `void hdDisableDevice(HHD hHD)`.
#[unsafe(no_mangle)]
pub extern "C" fn hdDisableDevice(h: Hhd) {
    let mut s = state();
    if s.check_handle(h) {
        s.device = None;
        s.current = HD_INVALID_HANDLE;
        s.force_output = false;
        s.in_frame = false;
        s.last_force = [0.0; 3];
    }
}

/// `void hdMakeCurrentDevice(HHD hHD)`.
#[unsafe(no_mangle)]
pub extern "C" fn hdMakeCurrentDevice(h: Hhd) {
    let mut s = state();
    if s.check_handle(h) {
        s.current = h;
    }
}

/// `HHD hdGetCurrentDevice(void)`.
#[unsafe(no_mangle)]
pub extern "C" fn hdGetCurrentDevice() -> Hhd {
    state().current
}

/// `void hdBeginFrame(HHD hHD)`.
#[unsafe(no_mangle)]
pub extern "C" fn hdBeginFrame(h: Hhd) {
    let mut s = state();
    if !s.check_handle(h) {
        return;
    }
    if s.in_frame {
        s.push_error(HD_ILLEGAL_BEGIN, 0);
        return;
    }
    s.in_frame = true;
    s.current = h;
    s.frame_force = [0.0; 3];
}

/// `void hdEndFrame(HHD hHD)`.
#[unsafe(no_mangle)]
pub extern "C" fn hdEndFrame(h: Hhd) {
    let mut s = state();
    if !s.in_frame {
        s.push_error(HD_ILLEGAL_END, 0);
        return;
    }
    if !s.check_handle(h) {
        return;
    }
    s.in_frame = false;
    s.last_force = if s.force_output {
        s.frame_force
    } else {
        [0.0; 3]
    };
    FRAMES.fetch_add(1, Ordering::AcqRel);
    if let Some((code, internal)) = s.servo_error.take() {
        s.push_error(code, internal);
    }
}

/// `HDErrorInfo hdGetError(void)`: pops the newest error.
#[unsafe(no_mangle)]
pub extern "C" fn hdGetError() -> HDErrorInfo {
    let mut s = state();
    let current = s.current;
    s.errors.pop().unwrap_or(HDErrorInfo {
        errorCode: HD_SUCCESS,
        internalErrorCode: 0,
        hHD: current,
    })
}

/// `void hdEnable(HDenum cap)`.
#[unsafe(no_mangle)]
pub extern "C" fn hdEnable(cap: c_uint) {
    let mut s = state();
    if s.device.is_none() {
        s.push_error(HD_INVALID_OPERATION, 0);
    } else if cap == HD_FORCE_OUTPUT {
        s.force_output = true;
    } else if !OTHER_CAPS.contains(&cap) {
        s.push_error(HD_INVALID_ENUM, 0);
    }
}

/// `void hdGetDoublev(HDenum pname, HDdouble *params)`: `HD_CURRENT_POSITION`,
/// `HD_CURRENT_FORCE` (3 doubles each), inside a frame.
///
/// # Safety
/// `params` is NULL or points to 3 writable doubles.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hdGetDoublev(pname: c_uint, params: *mut f64) {
    let mut s = state();
    if params.is_null() {
        s.push_error(HD_INVALID_VALUE, 0);
        return;
    }
    let v = match pname {
        HD_CURRENT_POSITION => s.position,
        HD_CURRENT_FORCE => s.frame_force,
        _ => {
            s.push_error(HD_INVALID_ENUM, 0);
            return;
        }
    };
    if !s.check_in_frame() {
        return;
    }
    // SAFETY: the caller passes room for the parameter's 3 doubles.
    unsafe { std::ptr::copy_nonoverlapping(v.as_ptr(), params, 3) };
}

/// `void hdGetIntegerv(HDenum pname, HDint *params)`: `HD_CURRENT_BUTTONS`, inside a frame.
///
/// # Safety
/// `params` is NULL or points to a writable int.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hdGetIntegerv(pname: c_uint, params: *mut c_int) {
    let mut s = state();
    if params.is_null() {
        s.push_error(HD_INVALID_VALUE, 0);
        return;
    }
    if pname != HD_CURRENT_BUTTONS {
        s.push_error(HD_INVALID_ENUM, 0);
        return;
    }
    if !s.check_in_frame() {
        return;
    }
    // SAFETY: the caller passes room for one int.
    unsafe { params.write(s.buttons) };
}

/// `void hdSetDoublev(HDenum pname, const HDdouble *params)`: `HD_CURRENT_FORCE`, inside a
/// frame.
///
/// # Safety
/// `params` is NULL or points to 3 readable doubles.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn hdSetDoublev(pname: c_uint, params: *const f64) {
    let mut s = state();
    if params.is_null() {
        s.push_error(HD_INVALID_VALUE, 0);
        return;
    }
    if pname != HD_CURRENT_FORCE {
        s.push_error(HD_INVALID_ENUM, 0);
        return;
    }
    if !s.check_in_frame() {
        return;
    }
    let mut f = [0.0f64; 3];
    // SAFETY: the caller passes the parameter's 3 doubles.
    unsafe { std::ptr::copy_nonoverlapping(params, f.as_mut_ptr(), 3) };
    let mag = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    if mag.is_nan() || mag > NOMINAL_MAX_FORCE_N {
        s.push_error(HD_EXCEEDED_MAX_FORCE, 0);
        return;
    }
    s.frame_force = f;
}

// ---------------------------------------------------------------------------------------------
// libHD: hdScheduler.h
// ---------------------------------------------------------------------------------------------

/// `void hdStartScheduler(void)`.
#[unsafe(no_mangle)]
pub extern "C" fn hdStartScheduler() {
    let mut thread = lock(&THREAD);
    if RUNNING.load(Ordering::Acquire) && thread.is_some() {
        return;
    }
    if let Some(old) = thread.take() {
        let _ = old.join(); // stopped from inside a callback: let it finish
    }
    RUNNING.store(true, Ordering::Release);
    match std::thread::Builder::new()
        .name("fake-hd-servo".into())
        .spawn(servo_loop)
    {
        Ok(h) => *thread = Some(h),
        Err(_) => {
            RUNNING.store(false, Ordering::Release);
            state().push_error(0x0304 /* HD_TIMER_ERROR */, 0);
        }
    }
}

/// `void hdStopScheduler(void)`: stops and joins the servo thread.
#[unsafe(no_mangle)]
pub extern "C" fn hdStopScheduler() {
    stop_scheduler();
}

/// `HDSchedulerHandle hdScheduleAsynchronous(HDSchedulerCallback, void *, HDushort)`.
#[unsafe(no_mangle)]
pub extern "C" fn hdScheduleAsynchronous(
    cb: Option<HdSchedulerCallback>,
    data: *mut c_void,
    priority: c_ushort,
) -> HdSchedulerHandle {
    let mut s = state();
    let Some(cb) = cb else {
        s.push_error(HD_INVALID_VALUE, 0);
        return 0;
    };
    if s.callbacks.len() >= MAX_CALLBACKS {
        s.push_error(HD_SCHEDULER_FULL, 0);
        return 0;
    }
    let handle = s.next_sched;
    s.next_sched = s.next_sched.wrapping_add(1);
    // Highest priority first; equal priorities in scheduling order.
    let at = s
        .callbacks
        .iter()
        .position(|e| e.priority < priority)
        .unwrap_or(s.callbacks.len());
    s.callbacks.insert(
        at,
        Entry {
            handle,
            cb,
            data: data as usize,
            priority,
        },
    );
    handle
}

/// `void hdUnschedule(HDSchedulerHandle)`: once it returns, the callback never runs again.
#[unsafe(no_mangle)]
pub extern "C" fn hdUnschedule(handle: HdSchedulerHandle) {
    // Off the servo thread, wait for a tick in progress (lock order: TICK, then STATE).
    let _tick = (!IN_SERVO.get()).then(|| lock(&TICK));
    let mut s = state();
    let before = s.callbacks.len();
    s.callbacks.retain(|e| e.handle != handle);
    if s.callbacks.len() == before {
        s.push_error(HD_INVALID_OPERATION, 0);
    }
}

// ---------------------------------------------------------------------------------------------
// Test controls
// ---------------------------------------------------------------------------------------------

/// Stops the scheduler and forgets everything (device, callbacks, errors, counters).
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_reset() {
    stop_scheduler();
    *state() = State::new();
    FRAMES.store(0, Ordering::Release);
}

/// Sets the stylus position (mm) that `hdGetDoublev(HD_CURRENT_POSITION)` returns.
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_set_position(x: f64, y: f64, z: f64) {
    state().position = [x, y, z];
}

/// Sets the button mask that `hdGetIntegerv(HD_CURRENT_BUTTONS)` returns.
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_set_buttons(mask: c_uint) {
    state().buttons = mask as c_int;
}

/// Writes the force (N) rendered by the last ended frame into `out[0..3]`.
///
/// # Safety
/// `out` is NULL or points to 3 writable doubles.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fake_hd_last_force(out: *mut f64) {
    if out.is_null() {
        return;
    }
    let f = state().last_force;
    // SAFETY: the caller passes room for 3 doubles.
    unsafe { std::ptr::copy_nonoverlapping(f.as_ptr(), out, 3) };
}

/// Makes the next `hdInitDevice` fail with `code` (and `internal`).
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_fail_init(code: c_uint, internal: c_int) {
    state().fail_init = Some((code, internal));
}

/// Makes the next ended frame push the error `code` (and `internal`).
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_inject_servo_error(code: c_uint, internal: c_int) {
    state().servo_error = Some((code, internal));
}

/// Frames ended since the last reset.
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_frames() -> u64 {
    FRAMES.load(Ordering::Acquire)
}

/// How many callbacks are scheduled.
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_scheduled() -> c_uint {
    state().callbacks.len() as c_uint
}

/// 1 while the servo thread runs, else 0.
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_scheduler_running() -> c_int {
    c_int::from(RUNNING.load(Ordering::Acquire))
}

/// 1 while a device is initialised (not yet disabled), else 0.
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_device_initialized() -> c_int {
    c_int::from(state().device.is_some())
}

/// 1 while `HD_FORCE_OUTPUT` is enabled, else 0.
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_force_output() -> c_int {
    c_int::from(state().force_output)
}

/// How many errors are on the stack.
#[unsafe(no_mangle)]
pub extern "C" fn fake_hd_pending_errors() -> c_uint {
    state().errors.len() as c_uint
}

/// Copies the name the last `hdInitDevice` got into `buf` (NUL-terminated, truncated to
/// `len`); returns its length, or -1 for NULL (`HD_DEFAULT_DEVICE`) and before any init since
/// the last reset.
///
/// # Safety
/// `buf` is NULL or points to `len` writable bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fake_hd_last_init_name(buf: *mut c_char, len: usize) -> isize {
    let s = state();
    let Some(name) = &s.last_init_name else {
        return -1;
    };
    if !buf.is_null() && len > 0 {
        let n = name.len().min(len - 1);
        // SAFETY: `n + 1 <= len` bytes fit in the caller's buffer.
        unsafe {
            std::ptr::copy_nonoverlapping(name.as_ptr().cast::<c_char>(), buf, n);
            buf.add(n).write(0);
        }
    }
    name.len() as isize
}
