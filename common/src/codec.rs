//! The only encode/decode entry points for [`Message`]s on the wire.
//!
//! # Frame
//! ```text
//! offset 0  2 bytes  magic  b"TO"
//! offset 2  2 bytes  wire version, u16 little-endian (= WIRE_VERSION)
//! offset 4  ...      body: bincode 2, `config::standard()` (little-endian, varint integers),
//!                    serde encoding of `Message`
//! ```
//! The whole frame (header included) is at most [`MAX_PAYLOAD_BYTES`].
//!
//! Decoding checks, in this order: length ([`DecodeError::TooLarge`],
//! [`DecodeError::Truncated`]), magic, version (before the body is parsed, so a
//! peer speaking another version is reported as [`DecodeError::Version`], not
//! as garbage), body ([`DecodeError::Malformed`], [`DecodeError::TrailingBytes`]),
//! then [`Message::validate`] ([`DecodeError::Invalid`]). Encoding validates too, so both directions only
//! ever carry finite, in-range values. Nothing here panics on any input.
//!
//! For counting and logging failures on a 1 kHz stream without flooding the
//! log: [`DecodeStats`] (and `link::ratelog::RateLimitedLog`).

use thiserror::Error;

use crate::msg::{InvalidValue, Message, WIRE_VERSION};

/// Frame magic, the first two bytes of every frame.
pub const MAGIC: [u8; 2] = *b"TO";
/// Header length: magic + version.
pub const HEADER_LEN: usize = 4;
/// Largest frame (header + body) accepted by [`encode`] and [`decode`], in bytes.
pub const MAX_PAYLOAD_BYTES: usize = 1024;

type Config = bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<MAX_PAYLOAD_BYTES>,
>;

/// bincode configuration of the body; the limit bounds what decoding may
/// claim (e.g. a string length), so a hostile length prefix cannot allocate.
fn config() -> Config {
    bincode::config::standard().with_limit::<MAX_PAYLOAD_BYTES>()
}

/// Why a frame was refused by [`decode`].
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DecodeError {
    /// The frame is longer than [`MAX_PAYLOAD_BYTES`].
    #[error("frame of {len} bytes exceeds the limit of {max} bytes")]
    TooLarge {
        /// Frame length (bytes).
        len: usize,
        /// The limit (bytes).
        max: usize,
    },
    /// The frame is shorter than the header.
    #[error("frame of {len} bytes is shorter than the {HEADER_LEN}-byte header")]
    Truncated {
        /// Frame length (bytes).
        len: usize,
    },
    /// The first two bytes are not [`MAGIC`].
    #[error("bad magic {got:02x?} (expected {MAGIC:02x?}): not a teleop frame")]
    BadMagic {
        /// The first two bytes received.
        got: [u8; 2],
    },
    /// The peer speaks another wire version.
    #[error("peer wire version {got}, this build speaks {expected}: upgrade one of the stations")]
    Version {
        /// Version in the frame.
        got: u16,
        /// [`WIRE_VERSION`].
        expected: u16,
    },
    /// The body could not be parsed (bincode's error text).
    #[error("malformed body: {0}")]
    Malformed(String),
    /// The body parsed but bytes were left over.
    #[error("{0} trailing bytes after the body")]
    TrailingBytes(usize),
    /// The body parsed but a value fails [`Message::validate`] (its text is the value's).
    #[error(transparent)]
    Invalid(#[from] InvalidValue),
}

/// The variant of a [`DecodeError`], without data: for counters and rate limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DecodeErrorKind {
    /// [`DecodeError::TooLarge`].
    TooLarge,
    /// [`DecodeError::Truncated`].
    Truncated,
    /// [`DecodeError::BadMagic`].
    BadMagic,
    /// [`DecodeError::Version`].
    Version,
    /// [`DecodeError::Malformed`].
    Malformed,
    /// [`DecodeError::TrailingBytes`].
    TrailingBytes,
    /// [`DecodeError::Invalid`] of [`InvalidValue::NonFinite`].
    NonFinite,
    /// [`DecodeError::Invalid`] of [`InvalidValue::OutOfRange`].
    OutOfRange,
}

impl DecodeErrorKind {
    /// Number of kinds.
    pub const COUNT: usize = 8;
    /// Every kind, in [`DecodeErrorKind::index`] order.
    pub const ALL: [DecodeErrorKind; Self::COUNT] = [
        DecodeErrorKind::TooLarge,
        DecodeErrorKind::Truncated,
        DecodeErrorKind::BadMagic,
        DecodeErrorKind::Version,
        DecodeErrorKind::Malformed,
        DecodeErrorKind::TrailingBytes,
        DecodeErrorKind::NonFinite,
        DecodeErrorKind::OutOfRange,
    ];

    /// Dense index in `0..COUNT`.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Short snake_case name, for logs and metrics.
    pub fn name(self) -> &'static str {
        match self {
            DecodeErrorKind::TooLarge => "too_large",
            DecodeErrorKind::Truncated => "truncated",
            DecodeErrorKind::BadMagic => "bad_magic",
            DecodeErrorKind::Version => "version",
            DecodeErrorKind::Malformed => "malformed",
            DecodeErrorKind::TrailingBytes => "trailing_bytes",
            DecodeErrorKind::NonFinite => "non_finite",
            DecodeErrorKind::OutOfRange => "out_of_range",
        }
    }
}

impl DecodeError {
    /// The kind of this error.
    pub fn kind(&self) -> DecodeErrorKind {
        match self {
            DecodeError::TooLarge { .. } => DecodeErrorKind::TooLarge,
            DecodeError::Truncated { .. } => DecodeErrorKind::Truncated,
            DecodeError::BadMagic { .. } => DecodeErrorKind::BadMagic,
            DecodeError::Version { .. } => DecodeErrorKind::Version,
            DecodeError::Malformed(_) => DecodeErrorKind::Malformed,
            DecodeError::TrailingBytes(_) => DecodeErrorKind::TrailingBytes,
            DecodeError::Invalid(InvalidValue::NonFinite { .. }) => DecodeErrorKind::NonFinite,
            DecodeError::Invalid(InvalidValue::OutOfRange { .. }) => DecodeErrorKind::OutOfRange,
        }
    }
}

/// Why [`encode`] refused a message.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum EncodeError {
    /// The message fails [`Message::validate`].
    #[error("refusing to encode an invalid message: {0}")]
    Invalid(#[source] InvalidValue),
    /// The encoded frame would exceed [`MAX_PAYLOAD_BYTES`].
    #[error("encoded frame of {len} bytes exceeds the limit of {max} bytes")]
    TooLarge {
        /// Encoded frame length (bytes).
        len: usize,
        /// The limit (bytes).
        max: usize,
    },
    /// bincode failed (its error text).
    #[error("bincode: {0}")]
    Bincode(String),
}

/// Encodes `msg` into a new frame. See [`encode_into`] to reuse a buffer.
pub fn encode(msg: &Message) -> Result<Vec<u8>, EncodeError> {
    let mut buf = Vec::with_capacity(256);
    encode_into(msg, &mut buf)?;
    Ok(buf)
}

/// Encodes `msg` into `buf`, replacing its contents.
///
/// `buf` is cleared first and its allocation reused, so a loop that keeps one
/// buffer does not allocate once it has grown to the largest frame. On error,
/// `buf` is left empty. Refuses messages that fail [`Message::validate`] or
/// whose frame would exceed [`MAX_PAYLOAD_BYTES`].
pub fn encode_into(msg: &Message, buf: &mut Vec<u8>) -> Result<(), EncodeError> {
    buf.clear();
    msg.validate().map_err(EncodeError::Invalid)?;
    buf.extend_from_slice(&MAGIC);
    buf.extend_from_slice(&WIRE_VERSION.to_le_bytes());
    if let Err(e) = bincode::serde::encode_into_std_write(msg, buf, config()) {
        buf.clear();
        return Err(EncodeError::Bincode(e.to_string()));
    }
    if buf.len() > MAX_PAYLOAD_BYTES {
        let len = buf.len();
        buf.clear();
        return Err(EncodeError::TooLarge {
            len,
            max: MAX_PAYLOAD_BYTES,
        });
    }
    Ok(())
}

/// Decodes one frame. Never panics; see the module docs for the order of checks.
pub fn decode(bytes: &[u8]) -> Result<Message, DecodeError> {
    if bytes.len() > MAX_PAYLOAD_BYTES {
        return Err(DecodeError::TooLarge {
            len: bytes.len(),
            max: MAX_PAYLOAD_BYTES,
        });
    }
    let (header, body) = match bytes.split_first_chunk::<HEADER_LEN>() {
        Some(split) => split,
        None => return Err(DecodeError::Truncated { len: bytes.len() }),
    };
    let [m0, m1, v0, v1] = *header;
    if [m0, m1] != MAGIC {
        return Err(DecodeError::BadMagic { got: [m0, m1] });
    }
    let version = u16::from_le_bytes([v0, v1]);
    if version != WIRE_VERSION {
        return Err(DecodeError::Version {
            got: version,
            expected: WIRE_VERSION,
        });
    }
    let (msg, read): (Message, usize) = bincode::serde::decode_from_slice(body, config())
        .map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if read < body.len() {
        return Err(DecodeError::TrailingBytes(body.len() - read));
    }
    msg.validate()?;
    Ok(msg)
}

/// Counts of decode outcomes: frames accepted, and refusals per kind.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DecodeStats {
    ok: u64,
    errors: [u64; DecodeErrorKind::COUNT],
}

impl DecodeStats {
    /// All counts zero.
    pub fn new() -> Self {
        Self::default()
    }

    /// Counts the outcome of one [`decode`].
    pub fn record<T>(&mut self, result: &Result<T, DecodeError>) {
        match result {
            Ok(_) => self.record_ok(),
            Err(e) => self.record_error(e.kind()),
        }
    }

    /// Counts one accepted frame.
    pub fn record_ok(&mut self) {
        self.ok = self.ok.saturating_add(1);
    }

    /// Counts one refused frame of kind `kind`.
    pub fn record_error(&mut self, kind: DecodeErrorKind) {
        let n = &mut self.errors[kind.index()];
        *n = n.saturating_add(1);
    }

    /// Frames accepted.
    pub fn ok(&self) -> u64 {
        self.ok
    }

    /// Frames refused with kind `kind`.
    pub fn count(&self, kind: DecodeErrorKind) -> u64 {
        self.errors[kind.index()]
    }

    /// Frames refused, all kinds.
    pub fn errors(&self) -> u64 {
        self.errors.iter().fold(0u64, |a, &n| a.saturating_add(n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::*;
    use proptest::prelude::*;

    // ---- sample values ----------------------------------------------------

    fn command() -> Command {
        Command {
            session_id: 0x1234_5678_9abc_def0,
            seq: 1_000_000,
            sent_ns: 12_345_678_901_234,
            setpoint_pos_m: 0.123,
            setpoint_vel_mps: -0.05,
            deadman: true,
            stop_request: false,
            echo_seq: 999_999,
            echo_t_ns: 98_765_432_109_876,
            echo_hold_ns: 250_000,
        }
    }

    fn state() -> RobotState {
        RobotState {
            seq: 1_000_000,
            t_ns: 98_765_432_109_876,
            tick: 98_765_432,
            echo_seq: 999_998,
            echo_sent_ns: 12_345_678_901_234,
            hold_ns: 250_000,
            echo_session_id: 0x1234_5678_9abc_def0,
            pos_m: 0.12,
            vel_mps: -0.04,
            setpoint_pos_m: 0.123,
            force_n: -850.5,
            force_saturated: false,
            p1_pa: 8.0e6,
            p2_pa: 6.5e6,
            u_v: 1.25,
            us_v: -0.5,
            ps_pa: 7e6,
            gains: [12.0, 0.5, 0.01],
            safety: SafetyState::Armed,
            safety_reason: SafetyReason::None,
            authority_session_id: 0x1234_5678_9abc_def0,
        }
    }

    fn link() -> LinkReport {
        LinkReport {
            station: Station::Operator,
            t_ns: 5_000_000_000,
            state: LinkState::Degraded,
            rtt_p50_us: 400.0,
            rtt_p99_us: 900.0,
            rtt_p999_us: 2000.0,
            rtt_last_us: 420.0,
            jitter_us: 35.0,
            loss_frac: 0.01,
            stale_ms: 1.0,
            received: 10_000,
            lost: 100,
            decode_errors: 2,
            loop_overruns: 1,
            loop_late_p99_us: 20.0,
            loop_late_max_us: 80.0,
        }
    }

    fn tuning() -> TuningReport {
        TuningReport {
            window: 7,
            t_s: 70.0,
            gains: [12.0, 0.5, 0.01],
            candidate: Some([13.0, 0.4, 0.02]),
            real_ise_m2s: 1e-6,
            shadow_ise_m2s: Some(8e-7),
            linear_ise_est_m2s: 9e-7,
            outcome: SwitchOutcome::Switched,
            evaluations: 420,
            rejected: 3,
        }
    }

    fn event() -> Event {
        Event {
            station: Station::Robot,
            t_ns: 42,
            kind: EventKind::Note {
                text: "hello".into(),
            },
        }
    }

    fn samples() -> Vec<Message> {
        vec![
            command().into(),
            state().into(),
            link().into(),
            tuning().into(),
            event().into(),
            Event {
                station: Station::Robot,
                t_ns: 1,
                kind: EventKind::SafetyTransition {
                    from: SafetyState::Armed,
                    to: SafetyState::Stopping,
                    reason: SafetyReason::StaleCommand,
                },
            }
            .into(),
        ]
    }

    /// A frame with a valid header around a body encoded by bincode directly,
    /// bypassing `encode`'s validation.
    fn raw_frame(version: u16, msg: &Message) -> Vec<u8> {
        let mut f = MAGIC.to_vec();
        f.extend_from_slice(&version.to_le_bytes());
        f.extend(bincode::serde::encode_to_vec(msg, bincode::config::standard()).unwrap());
        f
    }

    // ---- strategies -------------------------------------------------------

    fn pos() -> impl Strategy<Value = f64> {
        -MAX_ABS_POS_M..=MAX_ABS_POS_M
    }
    fn vel() -> impl Strategy<Value = f64> {
        -MAX_ABS_VEL_MPS..=MAX_ABS_VEL_MPS
    }
    fn nonneg() -> impl Strategy<Value = f64> {
        prop_oneof![Just(0.0), 0.0..1e9, 0.0..f64::MAX]
    }
    fn gains() -> impl Strategy<Value = [f64; 3]> {
        [nonneg(), nonneg(), nonneg()]
    }
    fn station() -> impl Strategy<Value = Station> {
        prop_oneof![Just(Station::Operator), Just(Station::Robot)]
    }
    fn safety_state() -> impl Strategy<Value = SafetyState> {
        prop_oneof![
            Just(SafetyState::Disarmed),
            Just(SafetyState::Armed),
            Just(SafetyState::SpeedLimited),
            Just(SafetyState::Stopping),
            Just(SafetyState::Holding),
            Just(SafetyState::Faulted),
        ]
    }
    fn safety_reason() -> impl Strategy<Value = SafetyReason> {
        prop_oneof![
            Just(SafetyReason::None),
            Just(SafetyReason::StaleCommand),
            Just(SafetyReason::LivelinessLost),
            Just(SafetyReason::LinkLost),
            Just(SafetyReason::LinkDegraded),
            Just(SafetyReason::SensorFault),
            Just(SafetyReason::NonFinite),
            Just(SafetyReason::HoldFailure),
            Just(SafetyReason::OperatorStop),
            Just(SafetyReason::NotArmed),
            Just(SafetyReason::ShutdownStop),
        ]
    }

    prop_compose! {
        fn arb_command()(session_id in any::<u64>(), seq in any::<u64>(), sent_ns in any::<u64>(),
                         setpoint_pos_m in pos(), setpoint_vel_mps in vel(),
                         deadman in any::<bool>(), stop_request in any::<bool>(),
                         echo_seq in any::<u64>(), echo_t_ns in any::<u64>(), echo_hold_ns in any::<u64>()) -> Command {
            Command { session_id, seq, sent_ns, setpoint_pos_m, setpoint_vel_mps, deadman, stop_request, echo_seq, echo_t_ns, echo_hold_ns }
        }
    }

    prop_compose! {
        fn arb_state()(ids in any::<[u64; 8]>(), pos_m in pos(), vel_mps in vel(),
                       setpoint_pos_m in pos(), force_n in -MAX_ABS_FORCE_N..=MAX_ABS_FORCE_N,
                       force_saturated in any::<bool>(),
                       p1_pa in 0.0..=MAX_PRESSURE_PA, p2_pa in 0.0..=MAX_PRESSURE_PA,
                       u_v in -MAX_ABS_U_V..=MAX_ABS_U_V, us_v in -MAX_ABS_U_V..=MAX_ABS_U_V,
                       ps_pa in 0.0..=MAX_PRESSURE_PA, gains in gains(),
                       safety in safety_state(), safety_reason in safety_reason()) -> RobotState {
            RobotState {
                seq: ids[0], t_ns: ids[1], tick: ids[7], echo_seq: ids[2], echo_sent_ns: ids[3], hold_ns: ids[4],
                echo_session_id: ids[5], pos_m, vel_mps, setpoint_pos_m, force_n, force_saturated,
                p1_pa, p2_pa, u_v, us_v, ps_pa, gains, safety, safety_reason, authority_session_id: ids[6],
            }
        }
    }

    prop_compose! {
        fn arb_link()(station in station(), t_ns in any::<u64>(),
                      state in prop_oneof![Just(LinkState::Healthy), Just(LinkState::Degraded), Just(LinkState::Lost)],
                      f in [nonneg(), nonneg(), nonneg(), nonneg(), nonneg(), nonneg(), nonneg(), nonneg()],
                      loss_frac in 0.0..=1.0f64, counts in any::<[u64; 4]>()) -> LinkReport {
            LinkReport {
                station, t_ns, state, rtt_p50_us: f[0], rtt_p99_us: f[1], rtt_p999_us: f[2],
                rtt_last_us: f[3], jitter_us: f[4], loss_frac, stale_ms: f[5],
                received: counts[0], lost: counts[1], decode_errors: counts[2], loop_overruns: counts[3],
                loop_late_p99_us: f[6], loop_late_max_us: f[7],
            }
        }
    }

    prop_compose! {
        fn arb_tuning()(window in any::<u64>(), t_s in nonneg(), gains in gains(),
                        candidate in proptest::option::of(gains()),
                        real_ise_m2s in nonneg(), shadow_ise_m2s in proptest::option::of(nonneg()),
                        linear_ise_est_m2s in nonneg(),
                        outcome in prop_oneof![Just(SwitchOutcome::Switched), Just(SwitchOutcome::Kept),
                                               Just(SwitchOutcome::RolledBack), Just(SwitchOutcome::Rejected)],
                        evaluations in any::<u64>(), rejected in any::<u64>()) -> TuningReport {
            TuningReport { window, t_s, gains, candidate, real_ise_m2s, shadow_ise_m2s,
                           linear_ise_est_m2s, outcome, evaluations, rejected }
        }
    }

    fn arb_model_param() -> impl Strategy<Value = ModelParam> {
        (
            "[a-z_.]{1,64}",
            1e-15..1e6f64,
            0.1..=1.0f64,
            1.0..10.0f64,
            1e-15..1e6f64,
        )
            .prop_map(|(key, value, lo, hi, shadow)| ModelParam {
                key,
                value,
                q025: value * lo,
                q975: value * hi,
                shadow,
            })
    }

    prop_compose! {
        fn arb_model()(t_s in nonneg(), update in any::<u64>(), version in any::<u64>(),
                       outcome in prop_oneof![Just(ModelOutcome::Kept), Just(ModelOutcome::Swapped),
                                              Just(ModelOutcome::Skipped), Just(ModelOutcome::Fixed)],
                       source in prop_oneof![Just(ModelSource::Nominal), Just(ModelSource::Identified)],
                       reidentifying in any::<bool>(),
                       window_s in nonneg(), busy_ms in nonneg(),
                       params in proptest::collection::vec(arb_model_param(), 0..=MAX_MODEL_PARAMS)) -> ModelReport {
            ModelReport { t_s, update, version, outcome, source, reidentifying, window_s, busy_ms, params }
        }
    }

    fn arb_event_kind() -> impl Strategy<Value = EventKind> {
        prop_oneof![
            (safety_state(), safety_state(), safety_reason())
                .prop_map(|(from, to, reason)| EventKind::SafetyTransition { from, to, reason }),
            any::<u64>().prop_map(|session_id| EventKind::AuthorityRefused { session_id }),
            any::<u64>().prop_map(|session_id| EventKind::AuthorityGranted { session_id }),
            any::<u16>().prop_map(|got| EventKind::PeerVersionMismatch { got }),
            // At most 64 chars of at most 4 bytes: within MAX_NOTE_BYTES.
            "\\PC{0,64}".prop_map(|text| EventKind::Note { text }),
        ]
    }

    prop_compose! {
        fn arb_event()(station in station(), t_ns in any::<u64>(), kind in arb_event_kind()) -> Event {
            Event { station, t_ns, kind }
        }
    }

    fn round_trip(msg: Message) -> Result<(), TestCaseError> {
        let bytes = encode(&msg).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert!(bytes.len() <= MAX_PAYLOAD_BYTES);
        prop_assert_eq!(decode(&bytes), Ok(msg));
        Ok(())
    }

    proptest! {
        #[test]
        fn round_trip_command(m in arb_command()) { round_trip(m.into())?; }
        #[test]
        fn round_trip_state(m in arb_state()) { round_trip(m.into())?; }
        #[test]
        fn round_trip_link(m in arb_link()) { round_trip(m.into())?; }
        #[test]
        fn round_trip_tuning(m in arb_tuning()) { round_trip(m.into())?; }
        #[test]
        fn round_trip_model(m in arb_model()) { round_trip(m.into())?; }
        #[test]
        fn round_trip_event(m in arb_event()) { round_trip(m.into())?; }

        #[test]
        fn decode_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..1100)) {
            if let Ok(m) = decode(&bytes) {
                prop_assert_eq!(m.validate(), Ok(()));
            }
        }

        #[test]
        fn decode_arbitrary_body_behind_valid_header_never_panics(
            body in proptest::collection::vec(any::<u8>(), 0..300)
        ) {
            let mut f = MAGIC.to_vec();
            f.extend_from_slice(&WIRE_VERSION.to_le_bytes());
            f.extend(body);
            if let Ok(m) = decode(&f) {
                prop_assert_eq!(m.validate(), Ok(()));
            }
        }
    }

    // ---- frame and malformed input ----------------------------------------

    #[test]
    fn frame_header_layout() {
        let bytes = encode(&command().into()).unwrap();
        assert_eq!(&bytes[..2], b"TO");
        assert_eq!(u16::from_le_bytes([bytes[2], bytes[3]]), WIRE_VERSION);
    }

    #[test]
    fn encode_into_reuses_buffer() {
        let mut buf = Vec::with_capacity(MAX_PAYLOAD_BYTES);
        let ptr = buf.as_ptr();
        for m in samples() {
            encode_into(&m, &mut buf).unwrap();
            assert_eq!(buf, encode(&m).unwrap());
            assert_eq!(decode(&buf), Ok(m));
        }
        assert_eq!(buf.as_ptr(), ptr, "no reallocation");
        let mut bad = command();
        bad.setpoint_pos_m = f64::NAN;
        assert!(encode_into(&bad.into(), &mut buf).is_err());
        assert!(buf.is_empty(), "left empty on error");
    }

    #[test]
    fn short_inputs_are_truncated() {
        assert_eq!(decode(&[]), Err(DecodeError::Truncated { len: 0 }));
        assert_eq!(decode(b"T"), Err(DecodeError::Truncated { len: 1 }));
        assert_eq!(decode(b"TO"), Err(DecodeError::Truncated { len: 2 }));
        assert_eq!(decode(b"TO\x01"), Err(DecodeError::Truncated { len: 3 }));
        // Header only: the body is missing.
        let mut header = b"TO".to_vec();
        header.extend_from_slice(&WIRE_VERSION.to_le_bytes());
        assert_eq!(
            decode(&header).map_err(|e| e.kind()),
            Err(DecodeErrorKind::Malformed)
        );
    }

    #[test]
    fn wrong_magic() {
        let mut bytes = encode(&command().into()).unwrap();
        bytes[0] = b'X';
        assert_eq!(decode(&bytes), Err(DecodeError::BadMagic { got: *b"XO" }));
        assert_eq!(
            decode(&[0, 0, 1, 0, 0, 0]),
            Err(DecodeError::BadMagic { got: [0, 0] })
        );
    }

    #[test]
    fn other_versions_are_reported_before_the_body() {
        for got in [0u16, WIRE_VERSION - 1, WIRE_VERSION + 1, u16::MAX] {
            let f = raw_frame(got, &command().into());
            assert_eq!(
                decode(&f),
                Err(DecodeError::Version {
                    got,
                    expected: WIRE_VERSION
                })
            );
            // A future version with a body we cannot parse is still a version error.
            let mut garbage = f[..HEADER_LEN].to_vec();
            garbage.extend_from_slice(&[0xff; 40]);
            assert_eq!(
                decode(&garbage).map_err(|e| e.kind()),
                Err(DecodeErrorKind::Version)
            );
        }
        let err = decode(&raw_frame(WIRE_VERSION + 1, &command().into())).unwrap_err();
        let named = format!("version {}", WIRE_VERSION + 1);
        assert!(err.to_string().contains(&named), "{err}");
    }

    #[test]
    fn every_truncation_errors() {
        for m in samples() {
            let bytes = encode(&m).unwrap();
            for len in 0..bytes.len() {
                assert!(decode(&bytes[..len]).is_err(), "{} cut at {len}", m.name());
            }
        }
    }

    #[test]
    fn every_bit_flip_errors_or_is_valid() {
        for m in samples() {
            let bytes = encode(&m).unwrap();
            for i in 0..bytes.len() * 8 {
                let mut b = bytes.clone();
                b[i / 8] ^= 1 << (i % 8);
                match decode(&b) {
                    Ok(got) => assert_eq!(got.validate(), Ok(()), "bit {i}"),
                    Err(e) if i < 16 => assert_eq!(e.kind(), DecodeErrorKind::BadMagic),
                    Err(e) if i < 32 => assert_eq!(e.kind(), DecodeErrorKind::Version),
                    Err(_) => {}
                }
            }
        }
    }

    #[test]
    fn oversized_is_too_large() {
        let mut big = encode(&command().into()).unwrap();
        big.resize(MAX_PAYLOAD_BYTES + 1, 0);
        assert_eq!(
            decode(&big),
            Err(DecodeError::TooLarge {
                len: MAX_PAYLOAD_BYTES + 1,
                max: MAX_PAYLOAD_BYTES
            })
        );
        // At the limit the length is fine; the padding is trailing bytes.
        big.truncate(MAX_PAYLOAD_BYTES);
        assert_eq!(
            decode(&big).map_err(|e| e.kind()),
            Err(DecodeErrorKind::TrailingBytes)
        );
    }

    #[test]
    fn trailing_bytes() {
        let mut bytes = encode(&state().into()).unwrap();
        bytes.extend_from_slice(&[0, 1, 2]);
        assert_eq!(decode(&bytes), Err(DecodeError::TrailingBytes(3)));
    }

    #[test]
    fn long_note_is_refused_both_ways() {
        let long = Event {
            station: Station::Operator,
            t_ns: 0,
            kind: EventKind::Note {
                text: "x".repeat(MAX_NOTE_BYTES + 1),
            },
        };
        let err = InvalidValue::OutOfRange {
            field: "event.note.text",
        };
        assert_eq!(encode(&long.clone().into()), Err(EncodeError::Invalid(err)));
        assert_eq!(
            decode(&raw_frame(WIRE_VERSION, &long.into())),
            Err(DecodeError::Invalid(err))
        );
    }

    #[test]
    fn hostile_string_length_does_not_allocate() {
        // Event, Robot, t_ns=0, Note, then a string length of u64::MAX.
        let mut f = raw_frame(WIRE_VERSION, &event().into());
        let prefix = f.len() - 1 - "hello".len();
        f.truncate(prefix);
        f.push(253);
        f.extend_from_slice(&u64::MAX.to_le_bytes());
        assert_eq!(
            decode(&f).map_err(|e| e.kind()),
            Err(DecodeErrorKind::Malformed)
        );
    }

    type CommandSetter = fn(&mut Command, f64);
    type StateSetter = fn(&mut RobotState, f64);

    fn command_fields() -> Vec<(&'static str, CommandSetter)> {
        vec![
            ("command.setpoint_pos_m", |c, x| c.setpoint_pos_m = x),
            ("command.setpoint_vel_mps", |c, x| c.setpoint_vel_mps = x),
        ]
    }

    fn state_fields() -> Vec<(&'static str, StateSetter)> {
        vec![
            ("state.pos_m", |s, x| s.pos_m = x),
            ("state.vel_mps", |s, x| s.vel_mps = x),
            ("state.setpoint_pos_m", |s, x| s.setpoint_pos_m = x),
            ("state.force_n", |s, x| s.force_n = x),
            ("state.p1_pa", |s, x| s.p1_pa = x),
            ("state.p2_pa", |s, x| s.p2_pa = x),
            ("state.u_v", |s, x| s.u_v = x),
            ("state.us_v", |s, x| s.us_v = x),
            ("state.ps_pa", |s, x| s.ps_pa = x),
            ("state.gains", |s, x| s.gains[0] = x),
            ("state.gains", |s, x| s.gains[1] = x),
            ("state.gains", |s, x| s.gains[2] = x),
        ]
    }

    fn check_refused(msg: Message, expected: InvalidValue) {
        assert_eq!(encode(&msg), Err(EncodeError::Invalid(expected)));
        assert_eq!(
            decode(&raw_frame(WIRE_VERSION, &msg)),
            Err(DecodeError::Invalid(expected))
        );
    }

    #[test]
    fn non_finite_floats_are_refused() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for (field, set) in command_fields() {
                let mut c = command();
                set(&mut c, bad);
                check_refused(c.into(), InvalidValue::NonFinite { field });
            }
            for (field, set) in state_fields() {
                let mut s = state();
                set(&mut s, bad);
                check_refused(s.into(), InvalidValue::NonFinite { field });
            }
        }
    }

    #[test]
    fn out_of_range_values_are_refused() {
        for (field, set) in command_fields() {
            for bad in [10.5, -11.0, 1e300] {
                let mut c = command();
                set(&mut c, bad);
                check_refused(c.into(), InvalidValue::OutOfRange { field });
            }
        }
        let cases: [(&'static str, StateSetter, f64); 11] = [
            ("state.pos_m", |s, x| s.pos_m = x, 10.01),
            ("state.pos_m", |s, x| s.pos_m = x, -10.01),
            ("state.setpoint_pos_m", |s, x| s.setpoint_pos_m = x, 20.0),
            ("state.vel_mps", |s, x| s.vel_mps = x, -10.5),
            ("state.force_n", |s, x| s.force_n = x, 1.1e5),
            ("state.p1_pa", |s, x| s.p1_pa = x, -1.0),
            ("state.p2_pa", |s, x| s.p2_pa = x, 1.5e8),
            ("state.u_v", |s, x| s.u_v = x, 101.0),
            ("state.us_v", |s, x| s.us_v = x, -101.0),
            ("state.ps_pa", |s, x| s.ps_pa = x, -1.0),
            ("state.gains", |s, x| s.gains[1] = x, -0.1),
        ];
        for (field, set, bad) in cases {
            let mut s = state();
            set(&mut s, bad);
            check_refused(s.into(), InvalidValue::OutOfRange { field });
        }
        let mut l = link();
        l.loss_frac = 1.5;
        check_refused(
            l.into(),
            InvalidValue::OutOfRange {
                field: "link.loss_frac",
            },
        );
        let mut l = link();
        l.rtt_p99_us = -1.0;
        check_refused(
            l.into(),
            InvalidValue::OutOfRange {
                field: "link.rtt_p99_us",
            },
        );
    }

    #[test]
    fn encoded_sizes_are_well_under_the_limit() {
        let c = encode(&command().into()).unwrap().len();
        let s = encode(&state().into()).unwrap().len();
        // Worst case: every u64 at its maximum varint width.
        let mut cmax = command();
        (cmax.session_id, cmax.seq, cmax.sent_ns) = (u64::MAX, u64::MAX, u64::MAX);
        let mut smax = state();
        (smax.seq, smax.t_ns, smax.echo_seq, smax.echo_sent_ns) =
            (u64::MAX, u64::MAX, u64::MAX, u64::MAX);
        (
            smax.hold_ns,
            smax.echo_session_id,
            smax.authority_session_id,
        ) = (u64::MAX, u64::MAX, u64::MAX);
        let cm = encode(&cmax.into()).unwrap().len();
        let sm = encode(&smax.into()).unwrap().len();
        eprintln!("encoded Command: {c} bytes (max {cm}); RobotState: {s} bytes (max {sm})");
        for m in samples() {
            eprintln!("encoded {}: {} bytes", m.name(), encode(&m).unwrap().len());
        }
        assert!(cm <= MAX_PAYLOAD_BYTES / 8, "{cm}");
        assert!(sm <= MAX_PAYLOAD_BYTES / 4, "{sm}");
        // Largest possible note: still under the limit.
        let note = Event {
            station: Station::Operator,
            t_ns: u64::MAX,
            kind: EventKind::Note {
                text: "x".repeat(MAX_NOTE_BYTES),
            },
        };
        assert!(encode(&note.into()).unwrap().len() <= MAX_PAYLOAD_BYTES / 2);
    }

    // ---- stats and rate-limited log ---------------------------------------

    #[test]
    fn decode_stats_count_per_kind() {
        let mut st = DecodeStats::new();
        let good = encode(&command().into()).unwrap();
        st.record(&decode(&good));
        st.record(&decode(&good));
        st.record(&decode(&[]));
        st.record(&decode(b"XXXXXXXX"));
        st.record(&decode(&raw_frame(WIRE_VERSION + 1, &command().into())));
        assert_eq!(st.ok(), 2);
        assert_eq!(st.count(DecodeErrorKind::Truncated), 1);
        assert_eq!(st.count(DecodeErrorKind::BadMagic), 1);
        assert_eq!(st.count(DecodeErrorKind::Version), 1);
        assert_eq!(st.count(DecodeErrorKind::Malformed), 0);
        assert_eq!(st.errors(), 3);
    }

    #[test]
    fn error_kinds_are_dense() {
        for (i, k) in DecodeErrorKind::ALL.iter().enumerate() {
            assert_eq!(k.index(), i);
            assert!(!k.name().is_empty());
        }
    }
}
