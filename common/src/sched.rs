//! Scheduling of the calling thread (the stations' 1 kHz loops ask for a real-time class).

/// Asks for SCHED_FIFO at `priority` (1..=99, thread-priority's cross-platform scale) for the
/// calling thread; returns whether it was granted (it needs CAP_SYS_NICE or an rtprio limit).
pub fn make_realtime(priority: u8) -> bool {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let Ok(p) = ThreadPriority::try_from(priority.min(99)) else {
        return false;
    };
    set_thread_priority_and_policy(
        thread_native_id(),
        p,
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .is_ok()
}
