//! The background threads' scheduling: the tuner and the re-identifier run at SCHED_IDLE,
//! and are put back on normal scheduling for the station's end.

use std::thread::JoinHandle;

/// Puts a background thread back on normal scheduling, for the station's end: at SCHED_IDLE
/// on a busy machine it may not run for seconds, and a process does not end before each of
/// its threads has run its own exit. Needs the right to raise a thread's policy
/// (CAP_SYS_NICE, which the stations have for SCHED_FIFO); without it the exit may wait for
/// the thread.
pub fn hasten<T>(handle: &JoinHandle<T>) {
    use std::os::unix::thread::JoinHandleExt;
    use thread_priority::{
        NormalThreadSchedulePolicy, ThreadPriority, ThreadPriorityOsValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy,
    };
    // Nice 0 (the value is also applied to the calling thread, which is at nice 0).
    if let Err(e) = set_thread_priority_and_policy(
        handle.as_pthread_t(),
        ThreadPriority::Os(ThreadPriorityOsValue::default()),
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
    ) {
        tracing::debug!("raising a background thread's priority for the exit was refused ({e:?})");
    }
}

/// SCHED_IDLE for the calling thread, or the lowest nice level when that is refused: it then
/// runs only when a core has nothing else to do, and any other thread that wakes preempts it
/// at once. Threads it starts inherit the policy.
pub fn lower_priority() {
    use thread_priority::{
        NormalThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let idle = set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle),
    );
    if let Err(e) = idle {
        tracing::debug!("SCHED_IDLE refused ({e:?}); nice 19 instead");
        if thread_priority::set_current_thread_priority(ThreadPriority::Min).is_err() {
            tracing::warn!("could not lower a background thread's priority");
        }
    }
}
