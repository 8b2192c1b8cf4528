//! The station's side of the link: the Zenoh session and what is declared on it.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, mpsc};

use teleop_common::clock::{Clock, MonotonicClock};
use teleop_common::keys::Keys;
use teleop_common::link::monitor::LinkMonitor;
use teleop_common::link::session::LinkSession;
use teleop_common::link::slot::latest_slot;
use teleop_common::msg::Command;

use super::parts::{RobotRun, StationError};
use crate::runtime::intake::{Authority, CommandIntake, IntakeEvent};
use crate::runtime::io::Publishers;

/// What the station declares on Zenoh and must undeclare (or forget) at the end.
pub(super) struct SessionParts {
    pub(super) session: LinkSession,
    pub(super) held: Box<dyn std::any::Any + Send>,
}

/// The station's side of the link: the session, the command intake on Zenoh's receive
/// thread, the operator's liveliness, the robot's token, the keys to publish on.
pub(super) struct StationLink {
    pub(super) session_parts: SessionParts,
    pub(super) keys: Keys,
    pub(super) intake: Arc<Mutex<CommandIntake>>,
    pub(super) events: mpsc::Receiver<IntakeEvent>,
    pub(super) slot: teleop_common::link::slot::SlotReader<Command>,
    pub(super) peer_alive: Arc<AtomicBool>,
}

impl StationLink {
    pub(super) fn open(
        r: &RobotRun,
        keys: &Keys,
        clock: MonotonicClock,
    ) -> Result<Self, StationError> {
        let cfg = &r.config;
        let session = LinkSession::open(&r.session)?;
        tracing::info!(zid = %session.id(), rig = %cfg.rig, "robot station: zenoh session open");
        let (slot_w, slot) = latest_slot::<Command>();
        let intake = Arc::new(Mutex::new(CommandIntake::new(
            slot_w,
            // The publisher thread reports its own stalls to the monitor (the same discount
            // as the loop's command watchdog): a frozen process is not a lost link.
            LinkMonitor::new(cfg.monitor).with_stall_discount_ms(cfg.safety.stall_discount_max_ms),
            Authority::new(cfg.authority_timeout_s),
        )));
        let (ev_tx, events) = mpsc::channel();
        let sub_intake = Arc::clone(&intake);
        let cmd_sub = session.subscribe(&keys.operator_cmd, move |decoded| {
            let now_s = clock.now_s();
            let now_ns = clock.elapsed().as_nanos() as u64;
            let ev = match sub_intake.lock() {
                Ok(mut g) => g.on_payload(decoded, now_s, now_ns),
                Err(_) => None,
            };
            if let Some(ev) = ev {
                let _ = ev_tx.send(ev);
            }
        })?;
        let peer_alive = Arc::new(AtomicBool::new(false));
        let alive_sub = session.watch_alive(&keys.alive_operator, Arc::clone(&peer_alive))?;
        let token = session.declare_alive(&keys.alive_robot)?;
        Ok(Self {
            session_parts: SessionParts {
                session,
                held: Box::new((cmd_sub, alive_sub, token)),
            },
            keys: keys.clone(),
            intake,
            events,
            slot,
            peer_alive,
        })
    }

    pub(super) fn publishers(&self) -> Result<Publishers, StationError> {
        let (s, k) = (&self.session_parts.session, &self.keys);
        Ok(Publishers {
            state: s.control_publisher(&k.robot_state)?,
            link: s.report_publisher(&k.robot_link)?,
            event: s.report_publisher(&k.robot_event)?,
            tuning: s.report_publisher(&k.robot_tuning)?,
            model: s.report_publisher(&k.robot_model)?,
            tuner: s.report_publisher(&k.robot_tuner)?,
        })
    }
}
