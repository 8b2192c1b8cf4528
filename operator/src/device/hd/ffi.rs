//! libHD's ABI (OpenHaptics 3.x `HD/hdDefines.h`, `hdDevice.h`, `hdScheduler.h`): types,
//! constants, error names, and its entry points looked up by name in the loaded library.

use std::ffi::{c_char, c_int, c_uint, c_ulong, c_ushort, c_void};

use super::super::DeviceError;

// ---------------------------------------------------------------------------------------------
// The C ABI (OpenHaptics 3.x, hdDefines.h / hdDevice.h / hdScheduler.h)
// ---------------------------------------------------------------------------------------------

/// `HHD`: a device handle.
pub(super) type Hhd = c_uint;
/// `HDenum`: a parameter or capability name.
pub(super) type HdEnum = c_uint;
/// `HDSchedulerHandle`: a scheduled callback.
pub(super) type HdSchedulerHandle = c_ulong;
/// `HDCallbackCode`: what a scheduler callback returns.
pub(super) type HdCallbackCode = c_uint;
/// `HDSchedulerCallback`: `HDCallbackCode (HDCALLBACK *)(void *pUserData)`.
pub(super) type HdSchedulerCallback = unsafe extern "C" fn(*mut c_void) -> HdCallbackCode;

/// `HDErrorInfo`, returned by value by `hdGetError`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct HdErrorInfo {
    /// `HDerror errorCode`: the `HD_` error code.
    pub(super) error_code: c_uint,
    /// `int internalErrorCode`: the device's own code.
    pub(super) internal_error_code: c_int,
    /// `HHD hHD`: the current device when the error occurred.
    pub(super) h_hd: Hhd,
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

/// Where [`HdDevice::open`](super::HdDevice::open) looks for libHD when
/// [`HdConfig::library`](super::HdConfig::library) is `None`, in order: the loader's search
/// path (`LD_LIBRARY_PATH`, `ld.so.cache`) under the development and the versioned run-time
/// name of OpenHaptics 3.4 for Linux, then the places its installer and the 3.x developer
/// edition put the library.
pub const DEFAULT_LIBRARY_PATHS: [&str; 6] = [
    "libHD.so",
    "libHD.so.3.4",
    "/usr/lib/libHD.so",
    "/usr/lib64/libHD.so",
    "/opt/OpenHaptics/Developer/lib/libHD.so",
    "/opt/OpenHaptics/lib/libHD.so",
];

/// The libHD entry points this backend uses, copied out of the loaded library. Valid only as
/// long as the `libloading::Library` they came from is loaded.
#[derive(Debug, Clone, Copy)]
pub(super) struct Api {
    pub(super) init_device: unsafe extern "C" fn(*const c_char) -> Hhd,
    pub(super) disable_device: unsafe extern "C" fn(Hhd),
    pub(super) make_current_device: unsafe extern "C" fn(Hhd),
    pub(super) enable: unsafe extern "C" fn(HdEnum),
    pub(super) start_scheduler: unsafe extern "C" fn(),
    pub(super) stop_scheduler: unsafe extern "C" fn(),
    pub(super) schedule_asynchronous:
        unsafe extern "C" fn(HdSchedulerCallback, *mut c_void, c_ushort) -> HdSchedulerHandle,
    pub(super) unschedule: unsafe extern "C" fn(HdSchedulerHandle),
    pub(super) begin_frame: unsafe extern "C" fn(Hhd),
    pub(super) end_frame: unsafe extern "C" fn(Hhd),
    pub(super) get_doublev: unsafe extern "C" fn(HdEnum, *mut f64),
    pub(super) get_integerv: unsafe extern "C" fn(HdEnum, *mut c_int),
    pub(super) set_doublev: unsafe extern "C" fn(HdEnum, *const f64),
    pub(super) get_error: unsafe extern "C" fn() -> HdErrorInfo,
}

impl Api {
    /// Looks every entry point up in `lib` (named `library` in errors).
    pub(super) fn load(lib: &libloading::Library, library: &str) -> Result<Api, DeviceError> {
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
    pub(super) fn pop_error(&self) -> Option<HdErrorInfo> {
        // SAFETY: `hdGetError(void)` takes nothing and returns the struct by value; the
        // library is loaded while `self` is in use.
        let e = unsafe { (self.get_error)() };
        (e.error_code != HD_SUCCESS).then_some(e)
    }

    /// `Err(Driver)` naming `call` when the newest error is not `HD_SUCCESS`.
    pub(super) fn check(&self, call: impl FnOnce() -> String) -> Result<(), DeviceError> {
        match self.pop_error() {
            None => Ok(()),
            Some(e) => Err(driver_error(call(), e.error_code, e.internal_error_code)),
        }
    }
}

/// A [`DeviceError::Driver`] for `code`.
pub(super) fn driver_error(call: String, code: u32, internal: i32) -> DeviceError {
    DeviceError::Driver {
        call,
        code,
        name: error_name(code),
        internal,
    }
}
