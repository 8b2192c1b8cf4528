//! What happens to every payload on the command key, on Zenoh's receive thread: decode
//! (errors counted and logged once per kind per second), command authority (the policy is
//! `control::authority`), the link monitor, and the latest-value slot the 1 kHz loop reads. Pure apart from the slot
//! write and the rate-limited log: time is an argument.

use teleop_common::codec::{DecodeError, DecodeStats};
use teleop_common::link::monitor::LinkMonitor;
use teleop_common::link::ratelog::RateLimitedLog;
use teleop_common::link::slot::SlotWriter;
use teleop_common::msg::{Command, Message};

pub use crate::control::authority::{Authority, Verdict};

/// What an intake step decided, for the caller to log or publish.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IntakeEvent {
    /// A session took authority.
    Granted(u64),
    /// A session was refused (reported once per session).
    Refused(u64),
    /// A payload failed to decode and this kind was not logged in the last second.
    DecodeError(teleop_common::codec::DecodeErrorKind),
}

/// The receive side of the command stream.
#[derive(Debug)]
pub struct CommandIntake {
    slot: SlotWriter<Command>,
    /// The robot-side link monitor, fed by every accepted command.
    pub monitor: LinkMonitor,
    /// Decode results by kind.
    pub stats: DecodeStats,
    log: RateLimitedLog,
    /// Command authority.
    pub authority: Authority,
    refused_reported: Vec<u64>,
    /// Commands refused for authority.
    pub refused: u64,
    /// Messages on the command key that were not commands.
    pub wrong_kind: u64,
}

impl CommandIntake {
    /// An intake writing accepted commands into `slot`.
    pub fn new(slot: SlotWriter<Command>, monitor: LinkMonitor, authority: Authority) -> Self {
        Self {
            slot,
            monitor,
            stats: DecodeStats::new(),
            log: RateLimitedLog::new(),
            authority,
            refused_reported: Vec::new(),
            refused: 0,
            wrong_kind: 0,
        }
    }

    /// Handles one payload that arrived at `now_s` (robot clock, seconds; `now_ns` the same
    /// instant in nanoseconds, for the RTT from the echo).
    pub fn on_payload(
        &mut self,
        decoded: Result<Message, DecodeError>,
        now_s: f64,
        now_ns: u64,
    ) -> Option<IntakeEvent> {
        self.stats.record(&decoded);
        let msg = match decoded {
            Ok(m) => m,
            Err(e) => {
                let k = e.kind();
                return self
                    .log
                    .should_log(k, now_s)
                    .then_some(IntakeEvent::DecodeError(k));
            }
        };
        let Message::Command(cmd) = msg else {
            self.wrong_kind += 1;
            return None;
        };
        let verdict = self.authority.judge(cmd.session_id, now_s);
        if verdict == Verdict::Refused {
            self.refused += 1;
            if !self.refused_reported.contains(&cmd.session_id) && self.refused_reported.len() < 64
            {
                self.refused_reported.push(cmd.session_id);
                return Some(IntakeEvent::Refused(cmd.session_id));
            }
            return None;
        }
        // RTT from the echo of our own state: now − echoed state time − operator hold.
        let rtt_s = (cmd.echo_seq != 0 && now_ns >= cmd.echo_t_ns)
            .then(|| (now_ns - cmd.echo_t_ns).saturating_sub(cmd.echo_hold_ns) as f64 * 1e-9);
        self.monitor.on_receive(now_s, cmd.seq, rtt_s);
        let session = cmd.session_id;
        self.slot.write(cmd, now_s);
        (verdict == Verdict::Granted).then_some(IntakeEvent::Granted(session))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::link::monitor::MonitorConfig;
    use teleop_common::link::slot::latest_slot;

    fn cmd(session_id: u64, seq: u64) -> Command {
        Command {
            session_id,
            seq,
            sent_ns: 0,
            setpoint_pos_m: 0.5,
            setpoint_vel_mps: 0.0,
            deadman: true,
            stop_request: false,
            echo_seq: 0,
            echo_t_ns: 0,
            echo_hold_ns: 0,
        }
    }

    #[test]
    fn refused_and_garbage_never_reach_the_slot() {
        let (w, mut r) = latest_slot::<Command>();
        let mut intake = CommandIntake::new(
            w,
            LinkMonitor::new(MonitorConfig::default()),
            Authority::new(1.0),
        );
        assert_eq!(
            intake.on_payload(Ok(Message::Command(cmd(1, 1))), 0.0, 0),
            Some(IntakeEvent::Granted(1))
        );
        assert_eq!(
            intake.on_payload(Ok(Message::Command(cmd(2, 1))), 0.001, 1_000_000),
            Some(IntakeEvent::Refused(2))
        );
        assert_eq!(
            intake.on_payload(Ok(Message::Command(cmd(2, 2))), 0.002, 2_000_000),
            None,
            "reported once"
        );
        let bad = teleop_common::codec::decode(&[0u8; 3]);
        assert!(matches!(
            intake.on_payload(bad.clone(), 0.003, 3_000_000),
            Some(IntakeEvent::DecodeError(_))
        ));
        assert_eq!(
            intake.on_payload(bad, 0.004, 4_000_000),
            None,
            "logged once per second"
        );
        let s = *r.latest().unwrap();
        assert_eq!((s.value.session_id, s.value.seq, s.count), (1, 1, 1));
        assert_eq!(intake.refused, 2);
        assert_eq!(intake.stats.errors(), 2);
    }

    #[test]
    fn rtt_from_the_echo() {
        let (w, _r) = latest_slot::<Command>();
        let mut intake = CommandIntake::new(
            w,
            LinkMonitor::new(MonitorConfig::default()),
            Authority::new(1.0),
        );
        let mut c = cmd(1, 1);
        c.echo_seq = 5;
        c.echo_t_ns = 1_000_000;
        c.echo_hold_ns = 300_000;
        intake.on_payload(Ok(Message::Command(c)), 0.0021, 2_100_000);
        let st = intake.monitor.stats(0.0021);
        assert!((st.rtt_last_us - 800.0).abs() < 1.0, "{}", st.rtt_last_us);
    }
}
