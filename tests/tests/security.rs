//! Security of the link: Zenoh TLS with client certificates (mTLS) and the
//! access control (ACL) of `deploy/zenoh/quic-*.json5`, on loopback.
//!
//! The transport is Zenoh's `quic/` link: TLS 1.3 inside QUIC, with the same certificates,
//! mTLS settings and ACL as the `tls/` link (TLS over TCP) of `deploy/zenoh/tls-*.json5`, which
//! Zenoh 1.10.2 implements unsoundly (eclipse-zenoh/zenoh#2557: the stations aborted under
//! 1 kHz traffic). Every secured test runs over both: `secured::<test>::quic` in CI,
//! `secured::<test>::tls` ignored (run them with `--ignored` to check a Zenoh upgrade).
//!
//! The certificates come from `deploy/certs/make-test-ca.sh`, run into a scratch directory (the
//! tests skip, saying so, only when openssl is missing). The Zenoh configurations are the
//! shipped files themselves, with only their certificate paths rewritten to the scratch
//! directory and their endpoints set to a free port (and, for the test's own client sessions,
//! a single connection attempt so that a refused session fails `open` at once).
//!
//! Where the ACL acts: Zenoh 1.x builds the ACL interceptors into every runtime's routing
//! tables, whatever its mode, and applies them to each of the runtime's own unicast links, in
//! both directions, keyed by the identity at the other end (the CN of the certificate the
//! other end presented). So peer-to-peer the robot (the listening peer) enforces it, and in the
//! router topology the router does; the router here is an in-process Zenoh runtime in router
//! mode opened from `quic-zenohd.json5` (zenohd is that runtime plus plugins, which these
//! files do not use; zenohd itself is not installed here).
//!
//! An ACL stops an identity's publication in one of two places, and the ACL checks tell which
//! (their publishers reach remote subscribers only, so a publisher's matching status says
//! whether its session was told of a subscription across its link): either the other end never
//! announces its subscription to that identity (egress `declare_subscriber` denied: the
//! publisher does not match and sends nothing), or it announces it and drops the publications
//! on arrival (ingress `put` denied: the publisher matches, sends, and nothing arrives).
//!
//! Every wait is bounded; a negative check ("nothing arrives") runs for a fixed number of
//! publication rounds while the positive control (the operator's publications) arrives in
//! the same rounds. Figures are printed with `eprintln!` (`--nocapture` shows them).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use serde_json::Value;
use teleop_common::keys::Keys;
use teleop_tests::harness::{
    self, LinkState, RobotEvent, SafetyState, Station, exclusive, free_port, is_any_link, is_link,
    is_safety_to, operator_status, operator_summary, robot_event, robot_status,
};
use wait_timeout::ChildExt;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Locality, SampleKind};
use zenoh::{Config, Session, Wait};

/// Upper bound for the certificate script.
const SCRIPT_TIMEOUT: Duration = Duration::from_secs(60);
/// Upper bound for opening one Zenoh session (Zenoh's own open/accept timeouts are 1 s).
const OPEN_TIMEOUT: Duration = Duration::from_secs(10);
/// Upper bound for the first sample of a positive check.
const DELIVERY_TIMEOUT: Duration = Duration::from_secs(10);
/// Publication rounds of an ACL check (each waits up to [`ROUND`] for deliveries).
const ROUNDS: usize = 100;
/// One round's wait for deliveries.
const ROUND: Duration = Duration::from_millis(20);
/// Tail collection after the last round.
const TAIL: Duration = Duration::from_millis(300);
/// Rounds of the no-certificate check (when its open does not fail outright).
const NOCERT_ROUNDS: usize = 100;
/// Arming: link Healthy 500 ms + deadman at 0.7 s + TLS session set-up; generous.
const ARM_TIMEOUT: Duration = Duration::from_secs(15);
/// Any single state change expected "soon".
const STEP: Duration = Duration::from_secs(5);

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests crate lives in the workspace")
        .to_path_buf()
}

/// The scratch certificate directory, made once per process by the repository's script;
/// `None` (and a message) when openssl is not installed.
fn certs() -> Option<&'static Path> {
    static CERTS: OnceLock<Option<PathBuf>> = OnceLock::new();
    CERTS
        .get_or_init(|| {
            let probe = Command::new("openssl")
                .arg("version")
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status();
            if probe.is_err() {
                eprintln!(
                    "SKIP security tests: openssl is not installed (needed by \
                     deploy/certs/make-test-ca.sh to make the test certificates)"
                );
                return None;
            }
            let dir = harness::scratch_file("certs").unwrap();
            let out = harness::scratch_file("make-test-ca.stdout").unwrap();
            let err = harness::scratch_file("make-test-ca.stderr").unwrap();
            let t0 = Instant::now();
            let mut child = Command::new("bash")
                .arg(root().join("deploy/certs/make-test-ca.sh"))
                .arg(&dir)
                .stdin(Stdio::null())
                .stdout(File::create(&out).unwrap())
                .stderr(File::create(&err).unwrap())
                .spawn()
                .expect("starting deploy/certs/make-test-ca.sh");
            let status = match child.wait_timeout(SCRIPT_TIMEOUT).unwrap() {
                Some(s) => s,
                None => {
                    let _ = child.kill();
                    let _ = child.wait();
                    panic!("make-test-ca.sh did not finish within {SCRIPT_TIMEOUT:?}");
                }
            };
            let stdout = std::fs::read_to_string(&out).unwrap_or_default();
            let stderr = std::fs::read_to_string(&err).unwrap_or_default();
            assert!(
                status.success(),
                "make-test-ca.sh failed ({status}):\n{stdout}\n{stderr}"
            );
            eprintln!(
                "certificates made in {:.2} s:\n{stdout}",
                t0.elapsed().as_secs_f64()
            );
            for f in [
                "ca.crt",
                "robot.key",
                "operator.key",
                "zenohd.key",
                "intruder.key",
            ] {
                let text = std::fs::read_to_string(dir.join(f)).unwrap();
                let pem = if f.ends_with(".key") {
                    "-----BEGIN PRIVATE KEY-----"
                } else {
                    "-----BEGIN CERTIFICATE-----"
                };
                assert!(text.starts_with(pem), "{f} is not {pem}");
            }
            Some(dir)
        })
        .as_deref()
}

/// A shipped Zenoh file with its certificate paths moved to `certs`.
fn shipped(name: &str, certs: &Path) -> String {
    let path = root().join("deploy/zenoh").join(name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    assert!(
        text.contains("deploy/certs/out/")
            || !(name.starts_with("tls-") || name.starts_with("quic-")),
        "{name} does not name deploy/certs/out/"
    );
    text.replace("deploy/certs/out/", &format!("{}/", certs.display()))
}

/// A station file presenting identity `id`'s key and certificate instead of `own`'s.
fn as_identity(text: &str, own: &str, id: &str) -> String {
    text.replace(&format!("/{own}.key\""), &format!("/{id}.key\""))
        .replace(&format!("/{own}.crt\""), &format!("/{id}.crt\""))
}

fn parse(text: &str, what: &str) -> Config {
    Config::from_json5(text).unwrap_or_else(|e| panic!("{what}: {e}"))
}

fn set(c: &mut Config, key: &str, value: &str) {
    c.insert_json5(key, value)
        .unwrap_or_else(|e| panic!("{key} = {value}: {e}"));
}

/// The secured transport a test runs on: `quic/` (TLS 1.3 inside QUIC, the shipped
/// `quic-*.json5`) or `tls/` (TLS over TCP, `tls-*.json5`; its tests are ignored while Zenoh's
/// tls/ link is unsound, eclipse-zenoh/zenoh#2557). Both read the same certificates and the
/// same `transport/link/tls` section.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sec {
    Quic,
    Tls,
}

impl Sec {
    /// The endpoint scheme, which is also the prefix of the shipped files.
    fn proto(self) -> &'static str {
        match self {
            Sec::Quic => "quic",
            Sec::Tls => "tls",
        }
    }

    /// The shipped file `<proto>-<base>`.
    fn file(self, base: &str) -> String {
        format!("{}-{base}", self.proto())
    }

    /// Of a shipped file's name.
    fn of(file: &str) -> Sec {
        if file.starts_with("quic-") {
            Sec::Quic
        } else {
            assert!(file.starts_with("tls-"), "{file} is not a secured file");
            Sec::Tls
        }
    }
}

/// A listening node (robot peer or router) from a shipped file, on `port`.
fn listener(file: &str, certs: &Path, port: u16) -> Config {
    let mut c = parse(&shipped(file, certs), file);
    set(
        &mut c,
        "listen/endpoints",
        &format!(r#"["{}/127.0.0.1:{port}"]"#, Sec::of(file).proto()),
    );
    c
}

/// A connecting station from a shipped file, presenting `id`'s certificate (or none), making
/// one connection attempt to `port` and failing `open` if it is refused.
fn connector(file: &str, own: &str, certs: &Path, id: Option<&str>, port: u16) -> Config {
    let text = shipped(file, certs);
    let text = match id {
        Some(id) => as_identity(&text, own, id),
        None => text,
    };
    let mut c = parse(&text, file);
    set(
        &mut c,
        "connect/endpoints",
        &format!(r#"["{}/127.0.0.1:{port}"]"#, Sec::of(file).proto()),
    );
    set(&mut c, "connect/timeout_ms", "0");
    set(&mut c, "connect/exit_on_failure", "true");
    if id.is_none() {
        // No client certificate: the key and certificate in the file are not even loaded.
        set(&mut c, "transport/link/tls/enable_mtls", "false");
    }
    c
}

/// Opens a session on another thread, bounded by [`OPEN_TIMEOUT`].
fn try_open(config: Config) -> Result<Session, String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(zenoh::open(config).wait().map_err(|e| e.to_string()));
    });
    match rx.recv_timeout(OPEN_TIMEOUT) {
        Ok(r) => r,
        Err(_) => Err(format!(
            "zenoh::open did not return within {OPEN_TIMEOUT:?}"
        )),
    }
}

fn open(config: Config, what: &str) -> Session {
    try_open(config).unwrap_or_else(|e| panic!("opening {what}: {e}"))
}

/// Is `other` among the peers or routers `s` has a session with?
fn linked(s: &Session, other: &Session) -> bool {
    let zid = other.zid();
    let info = s.info();
    info.peers_zid().wait().any(|z| z == zid) || info.routers_zid().wait().any(|z| z == zid)
}

/// Payload strings of every sample on `key`.
fn collect(s: &Session, key: &str) -> (Subscriber<()>, Receiver<String>) {
    let (tx, rx) = mpsc::channel();
    let sub = s
        .declare_subscriber(key.to_owned())
        .callback(move |sample| {
            let p = String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned();
            let _ = tx.send(p);
        })
        .wait()
        .unwrap_or_else(|e| panic!("subscribing to {key}: {e}"));
    (sub, rx)
}

/// Liveliness samples on `key` (history included): `true` for a token that appeared.
fn watch_alive(s: &Session, key: &str) -> (Subscriber<()>, Receiver<bool>) {
    let (tx, rx) = mpsc::channel();
    let sub = s
        .liveliness()
        .declare_subscriber(key.to_owned())
        .history(true)
        .callback(move |sample| {
            let _ = tx.send(sample.kind() == SampleKind::Put);
        })
        .wait()
        .unwrap_or_else(|e| panic!("watching {key}: {e}"));
    (sub, rx)
}

fn token(s: &Session, key: &str) -> LivelinessToken {
    s.liveliness()
        .declare_token(key.to_owned())
        .wait()
        .unwrap_or_else(|e| panic!("declaring token {key}: {e}"))
}

fn put(s: &Session, key: &str, payload: String) {
    s.put(key, payload)
        .wait()
        .unwrap_or_else(|e| panic!("put on {key}: {e}"));
}

/// Counts of received payloads by tag (the part before the first '-').
#[derive(Debug, Default)]
struct Tally(BTreeMap<String, usize>);

impl Tally {
    fn add(&mut self, payload: &str) {
        let tag = payload.split('-').next().unwrap_or("").to_owned();
        *self.0.entry(tag).or_default() += 1;
    }
    fn get(&self, tag: &str) -> usize {
        self.0.get(tag).copied().unwrap_or(0)
    }
    /// Waits up to `wait` for the first payload, then takes whatever else is queued.
    fn drain(&mut self, rx: &Receiver<String>, wait: Duration) {
        match rx.recv_timeout(wait) {
            Ok(p) => self.add(&p),
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return,
        }
        while let Ok(p) = rx.try_recv() {
            self.add(&p);
        }
    }
    fn take(&mut self, rx: &Receiver<String>) {
        while let Ok(p) = rx.try_recv() {
            self.add(&p);
        }
    }
}

/// Publishes `tag-i` on `key` from `s` until the first one reaches `rx`; returns the time to
/// the first delivery and the number of publications, or `None` after `timeout`.
fn put_until_received(
    s: &Session,
    key: &str,
    tag: &str,
    rx: &Receiver<String>,
    timeout: Duration,
) -> Option<(Duration, usize)> {
    let t0 = Instant::now();
    for i in 0.. {
        put(s, key, format!("{tag}-{i}"));
        match rx.recv_timeout(ROUND) {
            Ok(p) if p.starts_with(&format!("{tag}-")) => return Some((t0.elapsed(), i + 1)),
            Ok(_) | Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return None,
        }
        if t0.elapsed() >= timeout {
            return None;
        }
    }
    None
}

fn close(sessions: &[&Session]) {
    for s in sessions {
        if let Err(e) = s.close().wait() {
            eprintln!("closing a session: {e}");
        }
    }
}

#[test]
fn every_deploy_zenoh_file_loads() {
    // Zenoh's configuration refuses unknown keys: a misspelt key fails here.
    let dir = root().join("deploy/zenoh");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "json5") {
            Config::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            names.push(path.file_name().unwrap().to_string_lossy().into_owned());
        }
    }
    names.sort();
    eprintln!(
        "FIGURES every_deploy_zenoh_file_loads: {} files: {names:?}",
        names.len()
    );
    for expected in [
        "loopback-robot.json5",
        "loopback-operator.json5",
        "two-hosts-robot.json5",
        "two-hosts-operator.json5",
        "router-robot.json5",
        "router-operator.json5",
        "zenohd.json5",
        "tls-robot.json5",
        "tls-operator.json5",
        "tls-zenohd.json5",
        "tls-router-robot.json5",
        "tls-router-operator.json5",
        "quic-robot.json5",
        "quic-operator.json5",
        "quic-zenohd.json5",
        "quic-router-robot.json5",
        "quic-router-operator.json5",
    ] {
        assert!(names.iter().any(|n| n == expected), "{expected} is missing");
    }
}

fn mtls_admits_a_certificate_of_the_ca_and_refuses_a_session_without_one(sec: Sec) {
    let _g = exclusive();
    let Some(certs) = certs() else { return };
    let name = &format!(
        "mtls_admits_a_certificate_of_the_ca_and_refuses_a_session_without_one[{}]",
        sec.proto()
    );
    let keys = Keys::new(&format!("sec-mtls-{}", sec.proto())).unwrap();
    let port = free_port();
    let robot = open(
        listener(&sec.file("robot.json5"), certs, port),
        "the robot peer",
    );
    let (_cmd, cmd_rx) = collect(&robot, &keys.operator_cmd);

    // The operator's certificate: a session, and its commands arrive.
    let t0 = Instant::now();
    let op = open(
        connector(
            &sec.file("operator.json5"),
            "operator",
            certs,
            Some("operator"),
            port,
        ),
        "the operator with its certificate",
    );
    let open_ms = t0.elapsed().as_secs_f64() * 1e3;
    assert!(
        linked(&op, &robot),
        "the operator has no session with the robot"
    );
    let (first, sent) = put_until_received(
        &op,
        &keys.operator_cmd,
        "operator",
        &cmd_rx,
        DELIVERY_TIMEOUT,
    )
    .unwrap_or_else(|| {
        panic!("no command from the operator reached the robot within {DELIVERY_TIMEOUT:?}")
    });

    // No client certificate (same CA trusted, same endpoint): the TLS handshake is refused.
    let t1 = Instant::now();
    let nocert = try_open(connector(
        &sec.file("operator.json5"),
        "operator",
        certs,
        None,
        port,
    ));
    let refused_ms = t1.elapsed().as_secs_f64() * 1e3;
    let outcome = match nocert {
        Err(e) => {
            assert!(
                !e.contains("did not return"),
                "open without a certificate hung: {e}"
            );
            format!("open refused after {refused_ms:.0} ms: {e}")
        }
        Ok(s) => {
            // Should open fail to report it, nothing may get through either.
            assert!(
                !linked(&s, &robot),
                "a session without a certificate reached the robot"
            );
            let mut tally = Tally::default();
            for i in 0..NOCERT_ROUNDS {
                put(&s, &keys.operator_cmd, format!("nocert-{i}"));
                tally.drain(&cmd_rx, ROUND);
            }
            assert_eq!(
                tally.get("nocert"),
                0,
                "commands without a certificate arrived"
            );
            close(&[&s]);
            format!("open returned without a link; 0 of {NOCERT_ROUNDS} commands arrived")
        }
    };
    eprintln!(
        "FIGURES {name}: with the operator certificate: open {open_ms:.0} ms, first command \
         delivered {:.1} ms after {sent} put(s); without a client certificate: {outcome}",
        first.as_secs_f64() * 1e3
    );
    close(&[&op, &robot]);
}

/// The robot, operator and two impostors of one ACL check, and what each received.
struct AclRun {
    /// Commands the robot received, by sender tag.
    commands: Tally,
    /// States received by the operator, the intruder and the robot-certificate impostor.
    states: [usize; 3],
    /// Operator-token appearances the robot saw while only the impostors held one.
    spoofed_alive: usize,
    /// Robot-token appearances seen by the operator and by the intruder.
    robot_alive: [usize; 2],
    /// Time from the operator's token to the robot seeing it.
    operator_alive_ms: f64,
    /// States the operator identity published (spoofed) that reached the robot's subscriber.
    spoofed_states: usize,
    /// Whether each command publisher (intruder, impostor, operator) and the operator's
    /// spoofing state publisher knew of a matching subscriber at the end: a publisher that
    /// matches sends, so its publications were dropped by the ACL on arrival (ingress), while
    /// one that does not match was never told of the subscription (egress denied).
    matching: [bool; 4],
}

/// Runs the rounds of an ACL check: `robot` is the robot's session, `op` the operator's,
/// `intruder` one with the `intruder` certificate, `wrong` one with the robot's certificate
/// using the operator's configuration.
fn acl_rounds(
    keys: &Keys,
    robot: &Session,
    op: &Session,
    intruder: &Session,
    wrong: &Session,
) -> AclRun {
    let (_cmd, cmd_rx) = collect(robot, &keys.operator_cmd);
    // The robot also listens on its own state key, to catch states spoofed by the operator.
    let (_own, robot_state_rx) = collect(robot, &keys.robot_state);
    let (_op_alive, op_alive_rx) = watch_alive(robot, &keys.alive_operator);
    let _robot_token = token(robot, &keys.alive_robot);
    let (_s0, op_state) = collect(op, &keys.robot_state);
    let (_s1, intruder_state) = collect(intruder, &keys.robot_state);
    let (_s2, wrong_state) = collect(wrong, &keys.robot_state);
    let (_a0, op_sees_robot) = watch_alive(op, &keys.alive_robot);
    let (_a1, intruder_sees_robot) = watch_alive(intruder, &keys.alive_robot);
    // The impostors claim to be the operator on the liveliness key too.
    let _t1 = token(intruder, &keys.alive_operator);
    let _t2 = token(wrong, &keys.alive_operator);

    let publisher = |s: &Session, key: &str| {
        // Remote subscribers only: the matching status then says whether this session was
        // told of a subscription on the other side of its link.
        s.declare_publisher(key.to_owned())
            .allowed_destination(Locality::Remote)
            .wait()
            .unwrap_or_else(|e| panic!("declaring a publisher on {key}: {e}"))
    };
    let pubs = [
        publisher(intruder, &keys.operator_cmd),
        publisher(wrong, &keys.operator_cmd),
        publisher(op, &keys.operator_cmd),
        publisher(op, &keys.robot_state),
    ];
    let tags = ["intruder", "robot", "operator", "spoof"];
    let receivers = [&op_state, &intruder_state, &wrong_state];
    let mut commands = Tally::default();
    let mut states = [Tally::default(), Tally::default(), Tally::default()];
    let mut robot_states = Tally::default();
    for i in 0..ROUNDS {
        for (p, tag) in pubs.iter().zip(tags) {
            p.put(format!("{tag}-{i}"))
                .wait()
                .unwrap_or_else(|e| panic!("put {tag}: {e}"));
        }
        put(robot, &keys.robot_state, format!("state-{i}"));
        commands.drain(&cmd_rx, ROUND);
        for (t, rx) in states.iter_mut().zip(receivers) {
            t.take(rx);
        }
        robot_states.take(&robot_state_rx);
    }
    commands.drain(&cmd_rx, TAIL);
    for (t, rx) in states.iter_mut().zip(receivers) {
        t.take(rx);
    }
    robot_states.take(&robot_state_rx);
    let matching = pubs.each_ref().map(|p| {
        p.matching_status()
            .wait()
            .unwrap_or_else(|e| panic!("matching status: {e}"))
            .matching()
    });
    let spoofed_alive = op_alive_rx.try_iter().filter(|put| *put).count();
    let robot_alive = [
        op_sees_robot.try_iter().filter(|put| *put).count(),
        intruder_sees_robot.try_iter().filter(|put| *put).count(),
    ];

    // Now the operator's own token: the robot sees it.
    let t0 = Instant::now();
    let _t0 = token(op, &keys.alive_operator);
    let seen = op_alive_rx.recv_timeout(DELIVERY_TIMEOUT);
    assert_eq!(
        seen,
        Ok(true),
        "the robot did not see the operator's token within {DELIVERY_TIMEOUT:?}"
    );
    AclRun {
        commands,
        states: [
            states[0].get("state"),
            states[1].get("state"),
            states[2].get("state"),
        ],
        spoofed_alive,
        robot_alive,
        operator_alive_ms: t0.elapsed().as_secs_f64() * 1e3,
        spoofed_states: robot_states.get("spoof"),
        matching,
    }
}

fn check_acl(name: &str, r: &AclRun) {
    eprintln!(
        "FIGURES {name}: {ROUNDS} rounds; commands the robot received: operator {}, intruder {}, \
         robot-certificate impostor {}; states received: operator {}, intruder {}, impostor {}; \
         operator tokens the robot saw from the impostors {}; robot token seen by operator {}, \
         by intruder {}; operator's own token seen by the robot after {:.1} ms; states \
         spoofed by the operator identity that reached the robot {}; publishers matching a \
         subscriber (intruder cmd, impostor cmd, operator cmd, operator's spoofed state) {:?}",
        r.commands.get("operator"),
        r.commands.get("intruder"),
        r.commands.get("robot"),
        r.states[0],
        r.states[1],
        r.states[2],
        r.spoofed_alive,
        r.robot_alive[0],
        r.robot_alive[1],
        r.operator_alive_ms,
        r.spoofed_states,
        r.matching,
    );
    assert!(
        r.commands.get("operator") >= ROUNDS / 2,
        "{name}: only {} of {ROUNDS} operator commands arrived",
        r.commands.get("operator")
    );
    assert_eq!(
        r.commands.get("intruder"),
        0,
        "{name}: the intruder's commands arrived"
    );
    assert_eq!(
        r.commands.get("robot"),
        0,
        "{name}: the robot identity's commands arrived"
    );
    assert_eq!(
        r.commands.0.len(),
        1,
        "{name}: unexpected senders {:?}",
        r.commands
    );
    assert!(
        r.states[0] >= ROUNDS / 2,
        "{name}: only {} of {ROUNDS} states reached the operator",
        r.states[0]
    );
    assert_eq!(r.states[1], 0, "{name}: the intruder received states");
    assert_eq!(r.states[2], 0, "{name}: the impostor received states");
    assert_eq!(
        r.spoofed_alive, 0,
        "{name}: an impostor's operator token reached the robot"
    );
    assert!(
        r.robot_alive[0] >= 1,
        "{name}: the operator never saw the robot's token"
    );
    assert_eq!(
        r.robot_alive[1], 0,
        "{name}: the intruder saw the robot's token"
    );
    assert_eq!(
        r.spoofed_states, 0,
        "{name}: states spoofed by the operator reached the robot"
    );
    assert!(
        r.matching[2],
        "{name}: the operator's command publisher matched no subscriber"
    );
}

fn acl_on_the_robot_peer_admits_only_the_operator_identity(sec: Sec) {
    let _g = exclusive();
    let Some(certs) = certs() else { return };
    let name = &format!(
        "acl_on_the_robot_peer_admits_only_the_operator_identity[{}]",
        sec.proto()
    );
    let keys = Keys::new(&format!("sec-acl-p2p-{}", sec.proto())).unwrap();
    let port = free_port();
    let robot = open(
        listener(&sec.file("robot.json5"), certs, port),
        "the robot peer",
    );
    let file = &sec.file("operator.json5");
    let intruder = open(
        connector(file, "operator", certs, Some("intruder"), port),
        "intruder",
    );
    let wrong = open(
        connector(file, "operator", certs, Some("robot"), port),
        "robot-cert impostor",
    );
    let op = open(
        connector(file, "operator", certs, Some("operator"), port),
        "operator",
    );
    // A certificate of the CA is a valid TLS client whatever its CN: all three have a session.
    for (s, who) in [
        (&intruder, "intruder"),
        (&wrong, "impostor"),
        (&op, "operator"),
    ] {
        assert!(
            linked(s, &robot),
            "{name}: the {who} has no session with the robot"
        );
    }
    let r = acl_rounds(&keys, &robot, &op, &intruder, &wrong);
    check_acl(name, &r);
    close(&[&op, &wrong, &intruder, &robot]);
}

fn control_without_the_robot_acl_the_intruder_commands_arrive(sec: Sec) {
    // The control of the test above: the same intruder session against the same robot file
    // with only `access_control/enabled` turned off gets its commands through. So what stops
    // it above is the ACL, not TLS or the intruder's own configuration.
    let _g = exclusive();
    let Some(certs) = certs() else { return };
    let name = &format!(
        "control_without_the_robot_acl_the_intruder_commands_arrive[{}]",
        sec.proto()
    );
    let keys = Keys::new(&format!("sec-acl-control-{}", sec.proto())).unwrap();
    let port = free_port();
    let mut config = listener(&sec.file("robot.json5"), certs, port);
    set(&mut config, "access_control/enabled", "false");
    let robot = open(config, "the robot peer without ACL");
    let (_cmd, cmd_rx) = collect(&robot, &keys.operator_cmd);
    let intruder = open(
        connector(
            &sec.file("operator.json5"),
            "operator",
            certs,
            Some("intruder"),
            port,
        ),
        "intruder",
    );
    let got = put_until_received(
        &intruder,
        &keys.operator_cmd,
        "intruder",
        &cmd_rx,
        DELIVERY_TIMEOUT,
    );
    let (first, sent) = got.unwrap_or_else(|| {
        panic!("{name}: even without the ACL no intruder command arrived: the test is blind")
    });
    eprintln!(
        "FIGURES {name}: without the robot's ACL the intruder's first command arrived {:.1} ms \
         after {sent} put(s)",
        first.as_secs_f64() * 1e3
    );
    close(&[&intruder, &robot]);
}

fn acl_on_the_router_admits_only_the_station_identities(sec: Sec) {
    let _g = exclusive();
    let Some(certs) = certs() else { return };
    let name = &format!(
        "acl_on_the_router_admits_only_the_station_identities[{}]",
        sec.proto()
    );
    let keys = Keys::new(&format!("sec-acl-router-{}", sec.proto())).unwrap();
    let port = free_port();
    let router = open(
        listener(&sec.file("zenohd.json5"), certs, port),
        "the router",
    );
    let robot = open(
        connector(
            &sec.file("router-robot.json5"),
            "robot",
            certs,
            Some("robot"),
            port,
        ),
        "robot client",
    );
    let file = &sec.file("router-operator.json5");
    let intruder = open(
        connector(file, "operator", certs, Some("intruder"), port),
        "intruder",
    );
    let wrong = open(
        connector(file, "operator", certs, Some("robot"), port),
        "robot-cert impostor",
    );
    let op = open(
        connector(file, "operator", certs, Some("operator"), port),
        "operator",
    );
    for (s, who) in [
        (&robot, "robot"),
        (&intruder, "intruder"),
        (&wrong, "impostor"),
        (&op, "operator"),
    ] {
        assert!(
            linked(s, &router),
            "{name}: the {who} has no session with the router"
        );
    }
    let r = acl_rounds(&keys, &robot, &op, &intruder, &wrong);
    check_acl(name, &r);
    close(&[&op, &wrong, &intruder, &robot, &router]);
}

#[test]
fn plain_router_files_pass_the_teleop_key_space_only() {
    // zenohd.json5's ACL without TLS: no identities, the teleop key space only.
    let _g = exclusive();
    let name = "plain_router_files_pass_the_teleop_key_space_only";
    let keys = Keys::new("sec-plain-router").unwrap();
    let port = free_port();
    let ep = format!(r#"["tcp/127.0.0.1:{port}"]"#);
    let file = |f: &str| std::fs::read_to_string(root().join("deploy/zenoh").join(f)).unwrap();
    let mut rc = parse(&file("zenohd.json5"), "zenohd.json5");
    set(&mut rc, "listen/endpoints", &ep);
    let router = open(rc, "the router");
    let client = |f: &str| {
        let mut c = parse(&file(f), f);
        set(&mut c, "connect/endpoints", &ep);
        set(&mut c, "connect/timeout_ms", "0");
        open(c, f)
    };
    let robot = client("router-robot.json5");
    let op = client("router-operator.json5");
    let (_cmd, cmd_rx) = collect(&robot, &keys.operator_cmd);
    let (_other, other_rx) = collect(&robot, "elsewhere/cmd");
    let (_state, state_rx) = collect(&op, &keys.robot_state);
    let (first, _) = put_until_received(
        &op,
        &keys.operator_cmd,
        "operator",
        &cmd_rx,
        DELIVERY_TIMEOUT,
    )
    .unwrap_or_else(|| panic!("{name}: no command through the router"));
    put_until_received(
        &robot,
        &keys.robot_state,
        "state",
        &state_rx,
        DELIVERY_TIMEOUT,
    )
    .unwrap_or_else(|| panic!("{name}: no state through the router"));
    let mut tally = Tally::default();
    for i in 0..ROUNDS {
        put(&op, "elsewhere/cmd", format!("elsewhere-{i}"));
        put(&op, &keys.operator_cmd, format!("operator-{i}"));
        tally.drain(&cmd_rx, ROUND);
        tally.take(&other_rx);
    }
    tally.drain(&other_rx, TAIL);
    eprintln!(
        "FIGURES {name}: first command through the router after {:.1} ms; in {ROUNDS} rounds \
         {} commands and {} publications outside teleop/** arrived",
        first.as_secs_f64() * 1e3,
        tally.get("operator"),
        tally.get("elsewhere")
    );
    assert!(
        tally.get("operator") >= ROUNDS / 2,
        "{name}: commands lost: {tally:?}"
    );
    assert_eq!(
        tally.get("elsewhere"),
        0,
        "{name}: a key outside teleop/** was routed"
    );
    close(&[&op, &robot, &router]);
}

fn write_scratch(name: &str, text: &str) -> String {
    let p = harness::scratch_file(name).unwrap();
    std::fs::write(&p, text).unwrap();
    p.to_string_lossy().into_owned()
}

fn args(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| (*s).to_owned()).collect()
}

/// Why the end-to-end runs over TLS are `#[ignore]`d (see the report in the README).
const TLS_UNSOUND: &str = "Zenoh 1.10.2's TLS link reads and writes one rustls stream from two \
    tasks through an UnsafeCell (eclipse-zenoh/zenoh#2557): at 1 kHz both ways the stations \
    abort in rustls (Error::clone) or the link stalls; run with --ignored to check a Zenoh \
    upgrade";

/// Starts `teleop-robot run` with the Zenoh file `cfg` on endpoint `ep` (`--listen` or
/// `--connect`), without the tuner. `--duration-s 120` bounds its life even if this test
/// process dies before it can reap it.
fn spawn_robot(label: &str, cfg: &str, ep_flag: &str, ep: &str, rig: &str) -> Station {
    let bins = harness::bins().unwrap();
    Station::spawn(
        label,
        &bins.robot,
        &bins.root,
        &args(&[
            "run",
            "--zenoh",
            cfg,
            ep_flag,
            ep,
            "--rig-name",
            rig,
            "--no-tuner",
            "--duration-s",
            "120",
        ]),
    )
    .unwrap()
}

/// Starts a headless `teleop-operator run` with the Zenoh file `cfg`, connecting to `ep`,
/// for `secs` seconds. The deadman is pressed at 2 s (the robot arms on a release -> press
/// seen while the link has been Healthy and the operator alive), the motion starts at 3 s.
fn spawn_operator(label: &str, cfg: &str, ep: &str, rig: &str, secs: &str) -> Station {
    let bins = harness::bins().unwrap();
    Station::spawn(
        label,
        &bins.operator,
        &bins.root,
        &args(&[
            "run",
            "--zenoh",
            cfg,
            "--connect",
            ep,
            "--rig-name",
            rig,
            "--headless",
            "--intent",
            "sine",
            "--deadman",
            "2",
            "--start-s",
            "3",
            "--duration-s",
            secs,
        ]),
    )
    .unwrap()
}

/// Lines that show the robot taking an operator: link Healthy, command authority, Armed.
fn taken(lines: &[Value]) -> Vec<Value> {
    lines
        .iter()
        .filter(|v| {
            is_link(v, LinkState::Healthy)
                || matches!(robot_event(v), Some(RobotEvent::Authority(_)))
                || is_safety_to(v, SafetyState::Armed)
        })
        .cloned()
        .collect()
}

/// Waits for the robot to take the operator `op`: link Healthy on both sides, then Armed; the
/// operator then runs to its end. Returns the figures line.
fn arms(robot: &mut Station, op: &mut Station, t0: Instant) -> String {
    robot
        .wait_for(ARM_TIMEOUT, |v| is_link(v, LinkState::Healthy))
        .unwrap();
    let robot_healthy_s = t0.elapsed().as_secs_f64();
    op.wait_for(ARM_TIMEOUT, |v| is_link(v, LinkState::Healthy))
        .unwrap();
    let op_healthy_s = t0.elapsed().as_secs_f64();
    robot
        .wait_for(ARM_TIMEOUT, |v| is_safety_to(v, SafetyState::Armed))
        .unwrap();
    let armed_s = t0.elapsed().as_secs_f64();
    op.wait_exit(Duration::from_secs(30)).unwrap();
    let summary = op.wait_typed(STEP, operator_summary).unwrap();
    robot.terminate().unwrap();
    format!(
        "robot link Healthy after {robot_healthy_s:.2} s, operator link Healthy after \
         {op_healthy_s:.2} s, robot Armed after {armed_s:.2} s (deadman pressed at 2 s); \
         operator RTT p50 {:?} us p99 {:?} us",
        summary.rtt_p50_us, summary.rtt_p99_us,
    )
}

fn binaries_an_intruder_operator_cannot_reach_the_robot_over_mtls(sec: Sec) {
    // teleop-robot with tls-robot.json5, and the operator station with tls-operator.json5 but
    // the intruder's certificate: TLS admits it (a certificate of the CA), the robot's ACL
    // gives it nothing. (Little traffic flows, so Zenoh's TLS defect is not exercised here.)
    let _g = exclusive();
    let Some(certs) = certs() else { return };
    let name = &format!(
        "binaries_an_intruder_operator_cannot_reach_the_robot_over_mtls[{}]",
        sec.proto()
    );
    let keys = Keys::new(&format!("sec-e2e-intruder-{}", sec.proto())).unwrap();
    let port = free_port();
    let ep = format!("{}/127.0.0.1:{port}", sec.proto());
    let robot_cfg = write_scratch(
        &sec.file("robot.json5"),
        &shipped(&sec.file("robot.json5"), certs),
    );
    let op_text = shipped(&sec.file("operator.json5"), certs);
    let intruder_cfg = write_scratch(
        &sec.file("intruder.json5"),
        &as_identity(&op_text, "operator", "intruder"),
    );
    let mut robot = spawn_robot("sec-robot", &robot_cfg, "--listen", &ep, &keys.rig);
    robot.wait_for(STEP, is_any_link).unwrap();

    // The intruder's identity does get a session with the robot station...
    let probe = open(
        connector(
            &sec.file("operator.json5"),
            "operator",
            certs,
            Some("intruder"),
            port,
        ),
        "an intruder session to the robot station",
    );
    let robot_peers = probe.info().peers_zid().wait().count();
    assert_eq!(
        robot_peers, 1,
        "{name}: the intruder has no session with the robot station"
    );
    // ... but is never told of the robot's command subscription.
    let publisher = probe
        .declare_publisher(keys.operator_cmd.clone())
        .allowed_destination(Locality::Remote)
        .wait()
        .unwrap();
    let probe_matches = publisher.matching_status().wait().unwrap().matching();
    assert!(
        !probe_matches,
        "{name}: the intruder's publisher matches the robot's subscription"
    );
    drop(publisher);
    close(&[&probe]);

    // The whole operator station with the intruder's certificate, for 5 s (deadman at 2 s): a
    // genuine operator is Healthy within ~0.5 s and armed at ~2 s.
    let mut intruder = spawn_operator("sec-intruder", &intruder_cfg, &ep, &keys.rig, "5");
    intruder.wait_exit(Duration::from_secs(30)).unwrap();
    let robot_lines = robot.all_lines();
    let bad = taken(&robot_lines);
    assert!(
        bad.is_empty(),
        "{name}: the robot took the intruder: {bad:?}\n{}",
        robot.context()
    );
    let intruder_lines = intruder.all_lines();
    let intruder_healthy = intruder_lines
        .iter()
        .filter(|v| is_link(v, LinkState::Healthy))
        .count();
    assert_eq!(
        intruder_healthy, 0,
        "{name}: the intruder's link became Healthy"
    );
    let intruder_states = intruder_lines
        .iter()
        .filter_map(operator_status)
        .filter(|s| s.robot.is_some())
        .count();
    let intruder_status = intruder_lines.iter().filter_map(operator_status).count();
    assert!(
        intruder_status >= 3,
        "{name}: the intruder station did not run"
    );
    assert_eq!(
        intruder_states, 0,
        "{name}: the intruder received robot states"
    );
    let robot_links: Vec<LinkState> = robot_lines
        .iter()
        .filter_map(|v| match robot_event(v)? {
            RobotEvent::Link(l) => Some(l.state),
            _ => None,
        })
        .collect();
    let robot_safety: Vec<SafetyState> = robot_lines
        .iter()
        .filter_map(robot_status)
        .map(|s| s.safety)
        .collect();
    robot.terminate().unwrap();
    eprintln!(
        "FIGURES {name}: intruder session to the robot station: {robot_peers} peer, its command \
         publisher matching: {probe_matches}; intruder operator station for 5 s \
         ({intruder_status} status lines, 0 with a robot state, link never Healthy); robot: \
         link events {robot_links:?}, no authority event, status safety {robot_safety:?}"
    );
}

fn binaries_link_up_over_mtls(sec: Sec) {
    let _g = exclusive();
    let Some(certs) = certs() else { return };
    let name = &format!("binaries_link_up_over_mtls[{}]", sec.proto());
    if sec == Sec::Tls {
        eprintln!("{name}: {TLS_UNSOUND}");
    }
    let rig = &format!("sec-e2e-mtls-{}", sec.proto());
    let port = free_port();
    let ep = format!("{}/127.0.0.1:{port}", sec.proto());
    let robot_cfg = write_scratch(
        &sec.file("robot.json5"),
        &shipped(&sec.file("robot.json5"), certs),
    );
    let op_cfg = write_scratch(
        &sec.file("operator.json5"),
        &shipped(&sec.file("operator.json5"), certs),
    );
    let mut robot = spawn_robot("sec-robot", &robot_cfg, "--listen", &ep, rig);
    robot.wait_for(STEP, is_any_link).unwrap();
    let t0 = Instant::now();
    let mut op = spawn_operator("sec-operator", &op_cfg, &ep, rig, "6");
    let figures = arms(&mut robot, &mut op, t0);
    eprintln!("FIGURES {name}: {figures}");
}

/// Both binaries as clients of a router opened in this process (zenohd is that runtime plus
/// plugins; it is not installed here), from the shipped router and station files: `Some(sec)`
/// selects <proto>-zenohd.json5 + <proto>-router-*.json5 (certificates from the script),
/// `None` zenohd.json5 + router-*.json5. Returns the figures line.
fn through_a_router(name: &str, rig: &str, secured: Option<Sec>) -> String {
    let port = free_port();
    let (router_cfg, robot_text, op_text, ep) = if let Some(sec) = secured {
        let certs = certs().expect("checked by the caller");
        (
            listener(&sec.file("zenohd.json5"), certs, port),
            shipped(&sec.file("router-robot.json5"), certs),
            shipped(&sec.file("router-operator.json5"), certs),
            format!("{}/127.0.0.1:{port}", sec.proto()),
        )
    } else {
        let file = |f: &str| std::fs::read_to_string(root().join("deploy/zenoh").join(f)).unwrap();
        let ep = format!("tcp/127.0.0.1:{port}");
        let mut c = parse(&file("zenohd.json5"), "zenohd.json5");
        set(&mut c, "listen/endpoints", &format!(r#"["{ep}"]"#));
        (
            c,
            file("router-robot.json5"),
            file("router-operator.json5"),
            ep,
        )
    };
    let router = open(router_cfg, "the router");
    let robot_cfg = write_scratch("router-robot.json5", &robot_text);
    let op_cfg = write_scratch("router-operator.json5", &op_text);
    let mut robot = spawn_robot(&format!("{name}-robot"), &robot_cfg, "--connect", &ep, rig);
    robot.wait_for(STEP, is_any_link).unwrap();
    let t0 = Instant::now();
    let mut op = spawn_operator(&format!("{name}-operator"), &op_cfg, &ep, rig, "6");
    let figures = arms(&mut robot, &mut op, t0);
    close(&[&router]);
    figures
}

#[test]
fn binaries_link_up_through_a_router() {
    let _g = exclusive();
    let name = "binaries_link_up_through_a_router";
    let figures = through_a_router(name, "sec-e2e-router", None);
    eprintln!("FIGURES {name}: {figures}");
}

fn binaries_link_up_through_a_secured_router(sec: Sec) {
    let _g = exclusive();
    let Some(_) = certs() else { return };
    let name = &format!("binaries_link_up_through_a_secured_router[{}]", sec.proto());
    if sec == Sec::Tls {
        eprintln!("{name}: {TLS_UNSOUND}");
    }
    let figures = through_a_router(name, &format!("sec-e2e-{}-router", sec.proto()), Some(sec));
    eprintln!("FIGURES {name}: {figures}");
}

/// Each secured test runs over quic/ (`secured::<test>::quic`) and over tls/
/// (`secured::<test>::tls`, ignored until Zenoh's tls/ link is fixed).
macro_rules! over_both_transports {
    ($($test:ident),* $(,)?) => {
        mod secured {
            $(
                mod $test {
                    #[test]
                    fn quic() {
                        super::super::$test(super::super::Sec::Quic);
                    }

                    #[test]
                    #[ignore = "Zenoh 1.10.2's tls/ link is unsound (eclipse-zenoh/zenoh#2557); see TLS_UNSOUND"]
                    fn tls() {
                        super::super::$test(super::super::Sec::Tls);
                    }
                }
            )*
        }
    };
}

over_both_transports!(
    mtls_admits_a_certificate_of_the_ca_and_refuses_a_session_without_one,
    acl_on_the_robot_peer_admits_only_the_operator_identity,
    control_without_the_robot_acl_the_intruder_commands_arrive,
    acl_on_the_router_admits_only_the_station_identities,
    binaries_an_intruder_operator_cannot_reach_the_robot_over_mtls,
    binaries_link_up_over_mtls,
    binaries_link_up_through_a_secured_router,
);
