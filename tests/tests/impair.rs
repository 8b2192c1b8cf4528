//! Tests of the user-space impairment proxy (`teleop_tests::impair`) and of the
//! `teleop-impair` binary. Everything runs on 127.0.0.1 with ephemeral ports;
//! every await is bounded by a timeout.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_tests::impair::{
    self, Blackout, ImpairError, Impairment, Protocol, ProxyConfig, ProxyHandle, ProxyStats,
};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard, mpsc};
use tokio::time::{Instant, timeout};
use wait_timeout::ChildExt;

/// Upper bound for any single await in these tests.
const STEP_TIMEOUT: Duration = Duration::from_secs(10);
/// Number of round trips whose median is checked.
const RTT_SAMPLES: usize = 20;
/// Allowed excess of the median RTT above the configured value, in ms, at the least (the
/// proxy releases data within a fraction of a millisecond of its due time on a quiet
/// machine; a loaded one adds its own scheduling delay).
const RTT_MARGIN_MS: f64 = 1.5;
/// ... and as a fraction of the configured value: what the bound must tell apart is a delay
/// applied once each way from one applied twice (2×), not the host's speed, so it sits just
/// under 2× (a loaded shared host adds milliseconds of its own).
const RTT_MARGIN_FRAC: f64 = 0.9;
/// Upper bound for waiting on the timing lock (other tests may hold it).
const LOCK_TIMEOUT: Duration = Duration::from_secs(120);

/// Latency measurements hold this exclusively; load-generating tests hold it
/// shared, so they never run concurrently with a measurement on a small
/// machine.
static TIMING: RwLock<()> = RwLock::const_new(());

/// Exclusive access for a latency measurement.
async fn measuring() -> RwLockWriteGuard<'static, ()> {
    timeout(LOCK_TIMEOUT, TIMING.write())
        .await
        .expect("timed out waiting for the timing lock")
}

/// Shared access for a test that generates load but measures no latency.
async fn loading() -> RwLockReadGuard<'static, ()> {
    timeout(LOCK_TIMEOUT, TIMING.read())
        .await
        .expect("timed out waiting for the timing lock")
}

/// Awaits `fut` under [`STEP_TIMEOUT`], panicking with `what` on timeout.
async fn within<F: std::future::Future>(what: &str, fut: F) -> F::Output {
    timeout(STEP_TIMEOUT, fut)
        .await
        .unwrap_or_else(|_| panic!("timed out: {what}"))
}

fn loopback0() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

fn delay(delay_ms: f64) -> Impairment {
    Impairment {
        delay_ms,
        ..Impairment::default()
    }
}

/// TCP echo server; reports the instant each connection first receives data.
async fn spawn_tcp_echo() -> (SocketAddr, mpsc::UnboundedReceiver<Instant>) {
    let listener = TcpListener::bind(loopback0()).await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = mpsc::unbounded_channel();
    tokio::spawn(async move {
        while let Ok((mut sock, _)) = listener.accept().await {
            sock.set_nodelay(true).unwrap();
            let tx = tx.clone();
            tokio::spawn(async move {
                let mut buf = vec![0u8; 64 * 1024];
                let mut first = true;
                loop {
                    let n = match sock.read(&mut buf).await {
                        Ok(0) | Err(_) => break,
                        Ok(n) => n,
                    };
                    if first {
                        let _ = tx.send(Instant::now());
                        first = false;
                    }
                    if sock.write_all(&buf[..n]).await.is_err() {
                        break;
                    }
                }
            });
        }
    });
    (addr, rx)
}

/// UDP echo server.
async fn spawn_udp_echo() -> SocketAddr {
    let sock = UdpSocket::bind(loopback0()).await.unwrap();
    let addr = sock.local_addr().unwrap();
    tokio::spawn(async move {
        let mut buf = vec![0u8; 65_536];
        while let Ok((n, src)) = sock.recv_from(&mut buf).await {
            let _ = sock.send_to(&buf[..n], src).await;
        }
    });
    addr
}

async fn start_proxy(
    upstream: SocketAddr,
    impairment: Impairment,
    blackouts: Vec<Blackout>,
    protocol: Protocol,
) -> ProxyHandle {
    within(
        "proxy start",
        impair::start(ProxyConfig {
            listen: loopback0(),
            upstream,
            impairment,
            blackouts,
            protocol,
        }),
    )
    .await
    .unwrap()
}

async fn connect(addr: SocketAddr) -> TcpStream {
    let s = within("connect", TcpStream::connect(addr)).await.unwrap();
    s.set_nodelay(true).unwrap();
    s
}

fn median_ms(mut samples: Vec<Duration>) -> f64 {
    samples.sort();
    samples[samples.len() / 2].as_secs_f64() * 1000.0
}

/// Median echo round trip of a 16-byte message over an established stream.
async fn tcp_median_rtt_ms(stream: &mut TcpStream) -> f64 {
    let msg = *b"teleop-rtt-probe";
    let mut back = [0u8; 16];
    let mut samples = Vec::with_capacity(RTT_SAMPLES);
    for _ in 0..RTT_SAMPLES {
        let t0 = Instant::now();
        within("rtt write", stream.write_all(&msg)).await.unwrap();
        within("rtt read", stream.read_exact(&mut back))
            .await
            .unwrap();
        samples.push(t0.elapsed());
        assert_eq!(back, msg);
    }
    median_ms(samples)
}

/// Median echo round trip of a small datagram.
async fn udp_median_rtt_ms(sock: &UdpSocket) -> f64 {
    let mut samples = Vec::with_capacity(RTT_SAMPLES);
    let mut buf = [0u8; 64];
    for i in 0..RTT_SAMPLES as u32 {
        let msg = i.to_le_bytes();
        let t0 = Instant::now();
        within("udp send", sock.send(&msg)).await.unwrap();
        let n = within("udp recv", sock.recv(&mut buf)).await.unwrap();
        samples.push(t0.elapsed());
        assert_eq!(&buf[..n], &msg);
    }
    median_ms(samples)
}

/// Polls `stats` (1 ms period) until `cond` holds; bounded by [`STEP_TIMEOUT`].
async fn wait_stats(what: &str, handle: &ProxyHandle, cond: impl Fn(&ProxyStats) -> bool) {
    within(what, async {
        while !cond(&handle.stats()) {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    })
    .await;
}

/// The counters once the proxy has let go of everything it received
/// ([`ProxyHandle::quiesce`]): a counter is bumped after its write or send returns, so the
/// receiving side can see the last data before the counter does. Call it once the traffic
/// has reached the proxy and no more is coming; bounded by [`STEP_TIMEOUT`].
async fn quiesced(what: &str, handle: &ProxyHandle) -> ProxyStats {
    handle
        .quiesce(STEP_TIMEOUT)
        .await
        .unwrap_or_else(|e| panic!("{what}: {e}"))
}

fn assert_rtt(label: &str, median_ms: f64, expected_ms: f64) {
    println!("{label}: median RTT {median_ms:.2} ms (expected {expected_ms} ms)");
    let upper_ms = expected_ms + RTT_MARGIN_MS.max(RTT_MARGIN_FRAC * expected_ms);
    assert!(
        median_ms >= expected_ms && median_ms <= upper_ms,
        "{label}: median RTT {median_ms:.2} ms not in [{expected_ms}, {upper_ms}]"
    );
}

/// Checks that a TCP one-way delay of `delay_ms` gives a median echo round
/// trip of at least `2 delay` and well short of `4 delay` (see [`assert_rtt`]).
async fn check_tcp_delay(delay_ms: f64) {
    let _timing = measuring().await;
    let (echo, _) = spawn_tcp_echo().await;
    let proxy = start_proxy(echo, delay(delay_ms), vec![], Protocol::Tcp).await;
    let mut s = connect(proxy.local_addr()).await;
    let rtt = tcp_median_rtt_ms(&mut s).await;
    assert_rtt(&format!("tcp delay {delay_ms} ms"), rtt, 2.0 * delay_ms);
    // The client has every echo, so the proxy has read every byte both ways; its counters are
    // final once it has written them all.
    let st = quiesced("byte counters", &proxy).await;
    let want = 16 * RTT_SAMPLES as u64;
    assert_eq!(st.connections_accepted, 1);
    assert_eq!(st.client_to_upstream.bytes_forwarded, want);
    assert_eq!(st.upstream_to_client.bytes_forwarded, want);
    within("shutdown", proxy.shutdown()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_delay_5ms_gives_10ms_round_trip() {
    check_tcp_delay(5.0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_delay_20ms_gives_40ms_round_trip() {
    check_tcp_delay(20.0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_delay_50ms_gives_100ms_round_trip() {
    check_tcp_delay(50.0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_1mb_with_jitter_is_ordered_and_byte_exact() {
    let _timing = loading().await;
    let (echo, _) = spawn_tcp_echo().await;
    let imp = Impairment {
        delay_ms: 5.0,
        jitter_ms: 5.0,
        loss_frac: 0.0,
        seed: 7,
    };
    let proxy = start_proxy(echo, imp, vec![], Protocol::Tcp).await;
    let s = connect(proxy.local_addr()).await;
    let mut payload = vec![0u8; 1 << 20];
    ChaCha8Rng::seed_from_u64(42).fill_bytes(&mut payload);
    let (mut rd, mut wr) = s.into_split();
    let to_send = payload.clone();
    let writer = tokio::spawn(async move {
        // Small writes so that many chunks (each with its own jitter) are queued.
        for piece in to_send.chunks(4096) {
            wr.write_all(piece).await.unwrap();
        }
        wr.shutdown().await.unwrap();
    });
    let mut received = Vec::with_capacity(payload.len());
    within("read 1 MB echo", rd.read_to_end(&mut received))
        .await
        .unwrap();
    within("writer", writer).await.unwrap();
    assert_eq!(received.len(), payload.len());
    assert!(received == payload, "echoed bytes differ from sent bytes");
    within("shutdown", proxy.shutdown()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_blackout_now_holds_data_until_end_and_loses_nothing() {
    let (echo, mut first_byte) = spawn_tcp_echo().await;
    let proxy = start_proxy(echo, delay(5.0), vec![], Protocol::Tcp).await;
    let mut s = connect(proxy.local_addr()).await;
    // Establish the connection end to end before the blackout.
    within("warm-up write", s.write_all(b"x")).await.unwrap();
    let mut one = [0u8; 1];
    within("warm-up read", s.read_exact(&mut one))
        .await
        .unwrap();
    within("first byte report", first_byte.recv())
        .await
        .unwrap();

    let blackout_start = Instant::now();
    proxy.blackout_now(0.2);
    let blackout_end = blackout_start + Duration::from_millis(200);
    let mut payload = vec![0u8; 100_000];
    ChaCha8Rng::seed_from_u64(3).fill_bytes(&mut payload);
    within("write during blackout", s.write_all(&payload))
        .await
        .unwrap();
    let mut back = vec![0u8; payload.len()];
    within("read after blackout", s.read_exact(&mut back))
        .await
        .unwrap();
    let arrived = Instant::now();
    println!(
        "tcp blackout 200 ms: echo complete {:.1} ms after blackout start",
        (arrived - blackout_start).as_secs_f64() * 1000.0
    );
    assert!(arrived >= blackout_end, "data passed during the blackout");
    assert!(back == payload, "bytes lost or corrupted across blackout");
    within("shutdown", proxy.shutdown()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_scheduled_blackout_delays_first_arrival_at_server() {
    let (echo, mut first_byte) = spawn_tcp_echo().await;
    let before_start = Instant::now();
    let blackout = Blackout {
        at_s: 0.0,
        duration_s: 0.2,
    };
    let proxy = start_proxy(echo, delay(1.0), vec![blackout], Protocol::Tcp).await;
    // The proxy started after `before_start`, so its blackout ends no earlier.
    let blackout_end_lower_bound = before_start + Duration::from_millis(200);
    let mut s = connect(proxy.local_addr()).await;
    within("write", s.write_all(b"sent during blackout"))
        .await
        .unwrap();
    let arrival = within("server arrival", first_byte.recv()).await.unwrap();
    println!(
        "tcp scheduled blackout 0:0.2: server got first byte {:.1} ms after start",
        (arrival - before_start).as_secs_f64() * 1000.0
    );
    assert!(arrival >= blackout_end_lower_bound);
    let mut back = [0u8; 20];
    within("echo", s.read_exact(&mut back)).await.unwrap();
    assert_eq!(&back, b"sent during blackout");
    within("shutdown", proxy.shutdown()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_concurrent_connections_are_independent() {
    let _timing = loading().await;
    let (echo, _) = spawn_tcp_echo().await;
    let proxy = start_proxy(echo, delay(2.0), vec![], Protocol::Tcp).await;
    let addr = proxy.local_addr();
    let mut tasks = Vec::new();
    for i in 0..4u8 {
        tasks.push(tokio::spawn(async move {
            let mut s = connect(addr).await;
            let msg = vec![i; 10_000];
            let mut back = vec![0u8; msg.len()];
            for _ in 0..5 {
                within("write", s.write_all(&msg)).await.unwrap();
                within("read", s.read_exact(&mut back)).await.unwrap();
                assert_eq!(back, msg);
            }
        }));
    }
    for t in tasks {
        within("connection task", t).await.unwrap();
    }
    assert_eq!(quiesced("counters", &proxy).await.connections_accepted, 4);
    within("shutdown", proxy.shutdown()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_close_propagates_both_ways() {
    let listener = TcpListener::bind(loopback0()).await.unwrap();
    let upstream = listener.local_addr().unwrap();
    let proxy = start_proxy(upstream, delay(1.0), vec![], Protocol::Tcp).await;

    // Client half-closes: upstream sees EOF after the data.
    let mut c1 = connect(proxy.local_addr()).await;
    let (mut u1, _) = within("accept 1", listener.accept()).await.unwrap();
    within("write", c1.write_all(b"bye")).await.unwrap();
    within("client shutdown", c1.shutdown()).await.unwrap();
    let mut got = Vec::new();
    within("upstream read to eof", u1.read_to_end(&mut got))
        .await
        .unwrap();
    assert_eq!(got, b"bye");

    // Upstream closes: client sees EOF.
    let mut c2 = connect(proxy.local_addr()).await;
    let (u2, _) = within("accept 2", listener.accept()).await.unwrap();
    drop(u2);
    let mut buf = [0u8; 8];
    let n = within("client read eof", c2.read(&mut buf)).await.unwrap();
    assert_eq!(n, 0);
    within("shutdown", proxy.shutdown()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn set_impairment_changes_delay_for_new_data() {
    let _timing = measuring().await;
    let (echo, _) = spawn_tcp_echo().await;
    let proxy = start_proxy(echo, delay(5.0), vec![], Protocol::Tcp).await;
    let mut s = connect(proxy.local_addr()).await;
    let before = tcp_median_rtt_ms(&mut s).await;
    assert_rtt("tcp delay 5 ms", before, 10.0);
    proxy.set_impairment(delay(30.0));
    assert_eq!(proxy.impairment(), delay(30.0));
    let after = tcp_median_rtt_ms(&mut s).await;
    assert_rtt("tcp delay 30 ms after set_impairment", after, 60.0);
    assert!(proxy.try_set_impairment(delay(-1.0)).is_err());
    // Out of range values are clamped by set_impairment.
    proxy.set_impairment(Impairment {
        delay_ms: -3.0,
        loss_frac: 2.0,
        ..Impairment::default()
    });
    assert_eq!(proxy.impairment().delay_ms, 0.0);
    assert_eq!(proxy.impairment().loss_frac, 1.0);
    within("shutdown", proxy.shutdown()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_closes_connections_and_listener() {
    let (echo, _) = spawn_tcp_echo().await;
    let proxy = start_proxy(echo, delay(1.0), vec![], Protocol::Tcp).await;
    let addr = proxy.local_addr();
    let mut s = connect(addr).await;
    within("write", s.write_all(b"ping")).await.unwrap();
    let mut back = [0u8; 4];
    within("read", s.read_exact(&mut back)).await.unwrap();
    timeout(Duration::from_secs(2), proxy.shutdown())
        .await
        .expect("shutdown did not finish within 2 s");
    let mut buf = [0u8; 4];
    let r = within("read after shutdown", s.read(&mut buf)).await;
    assert!(matches!(r, Ok(0) | Err(_)), "connection still open: {r:?}");
    assert!(
        within("reconnect", TcpStream::connect(addr)).await.is_err(),
        "listener still accepting after shutdown"
    );
}

/// Sends `count` datagrams to a sink behind a lossy proxy and returns the
/// number the proxy dropped (checking that every other one reached the sink).
async fn udp_drops_for_seed(count: u64, loss_frac: f64, seed: u64) -> u64 {
    let sink = UdpSocket::bind(loopback0()).await.unwrap();
    let sink_addr = sink.local_addr().unwrap();
    let sunk = Arc::new(AtomicU64::new(0));
    let sunk2 = Arc::clone(&sunk);
    let sink_task = tokio::spawn(async move {
        let mut buf = [0u8; 256];
        while sink.recv(&mut buf).await.is_ok() {
            sunk2.fetch_add(1, Ordering::Relaxed);
        }
    });
    let imp = Impairment {
        loss_frac,
        seed,
        ..Impairment::default()
    };
    let proxy = start_proxy(sink_addr, imp, vec![], Protocol::Udp).await;
    let client = UdpSocket::bind(loopback0()).await.unwrap();
    client.connect(proxy.local_addr()).await.unwrap();
    // Batches small enough never to overflow socket buffers; wait for the
    // proxy to have seen each batch before sending the next.
    let batch = 50;
    let mut sent = 0u64;
    while sent < count {
        for _ in 0..batch.min(count - sent) {
            within("udp send", client.send(&sent.to_le_bytes()))
                .await
                .unwrap();
            sent += 1;
        }
        wait_stats("proxy received batch", &proxy, |s| {
            s.client_to_upstream.datagrams_received == sent
        })
        .await;
    }
    let stats = quiesced("all datagrams forwarded or dropped", &proxy)
        .await
        .client_to_upstream;
    assert_eq!(stats.datagrams_received, count);
    within("sink received all forwarded", async {
        while sunk.load(Ordering::Relaxed) < stats.datagrams_forwarded {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    })
    .await;
    assert_eq!(
        sunk.load(Ordering::Relaxed),
        count - stats.datagrams_dropped
    );
    within("shutdown", proxy.shutdown()).await;
    sink_task.abort();
    stats.datagrams_dropped
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_loss_5_percent_is_seeded_and_in_range() {
    let _timing = loading().await;
    let dropped = udp_drops_for_seed(2000, 0.05, 1234).await;
    println!(
        "udp loss 0.05 seed 1234: {dropped} of 2000 dropped ({:.2} %)",
        dropped as f64 / 20.0
    );
    assert!(
        (60..=140).contains(&dropped),
        "{dropped} of 2000 dropped, expected 3 %..7 %"
    );
    let again = udp_drops_for_seed(2000, 0.05, 1234).await;
    assert_eq!(dropped, again, "same seed and traffic must drop the same");
}

/// Checks that a UDP one-way delay of `delay_ms` gives a median echo round
/// trip of at least `2 delay` and well short of `4 delay` (see [`assert_rtt`]).
async fn check_udp_delay(delay_ms: f64) {
    let _timing = measuring().await;
    let echo = spawn_udp_echo().await;
    let proxy = start_proxy(echo, delay(delay_ms), vec![], Protocol::Udp).await;
    let client = UdpSocket::bind(loopback0()).await.unwrap();
    client.connect(proxy.local_addr()).await.unwrap();
    let rtt = udp_median_rtt_ms(&client).await;
    assert_rtt(&format!("udp delay {delay_ms} ms"), rtt, 2.0 * delay_ms);
    // The client has every echo, so the proxy has received every datagram both ways; the last
    // echo's counter may still be behind it.
    let st = quiesced("datagram counters", &proxy).await;
    assert_eq!(
        st.client_to_upstream.datagrams_forwarded,
        RTT_SAMPLES as u64
    );
    assert_eq!(
        st.upstream_to_client.datagrams_forwarded,
        RTT_SAMPLES as u64
    );
    within("shutdown", proxy.shutdown()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_delay_5ms_gives_10ms_round_trip() {
    check_udp_delay(5.0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_delay_20ms_gives_40ms_round_trip() {
    check_udp_delay(20.0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_delay_50ms_gives_100ms_round_trip() {
    check_udp_delay(50.0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_blackout_drops_then_recovers() {
    let echo = spawn_udp_echo().await;
    let proxy = start_proxy(echo, delay(1.0), vec![], Protocol::Udp).await;
    let client = UdpSocket::bind(loopback0()).await.unwrap();
    client.connect(proxy.local_addr()).await.unwrap();
    let mut buf = [0u8; 16];
    within("udp warm-up send", client.send(b"w")).await.unwrap();
    within("udp warm-up recv", client.recv(&mut buf))
        .await
        .unwrap();

    let blackout_start = Instant::now();
    proxy.blackout_now(0.2);
    within("udp send in blackout", client.send(b"lost"))
        .await
        .unwrap();
    // Received is counted before the datagram is dropped: wait for the one, then the other.
    wait_stats("datagram received", &proxy, |s| {
        s.client_to_upstream.datagrams_received == 2
    })
    .await;
    let st = quiesced("datagram dropped", &proxy).await;
    assert_eq!(st.client_to_upstream.datagrams_dropped, 1);

    // Probe until an echo comes back; that must be after the blackout.
    let recovered_at = within("udp recovery", async {
        loop {
            client.send(b"probe").await.unwrap();
            if let Ok(Ok(_)) = timeout(Duration::from_millis(20), client.recv(&mut buf)).await {
                break Instant::now();
            }
        }
    })
    .await;
    println!(
        "udp blackout 200 ms: first echo {:.1} ms after blackout start",
        (recovered_at - blackout_start).as_secs_f64() * 1000.0
    );
    assert!(recovered_at >= blackout_start + Duration::from_millis(200));
    within("shutdown", proxy.shutdown()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn quiesce_waits_for_held_data_and_says_what_is_held() {
    let _timing = loading().await;
    let echo = spawn_udp_echo().await;
    let proxy = start_proxy(echo, delay(300.0), vec![], Protocol::Udp).await;
    let client = UdpSocket::bind(loopback0()).await.unwrap();
    client.connect(proxy.local_addr()).await.unwrap();
    let mut buf = [0u8; 16];
    let sent = Instant::now();
    within("udp send", client.send(b"held")).await.unwrap();
    wait_stats("datagram received", &proxy, |s| {
        s.client_to_upstream.datagrams_received == 1
    })
    .await;
    // Held for 300 ms each way: quiesce returns once the datagram has left, and once its
    // echo, received in turn, has left too.
    let st = quiesced("datagram forwarded", &proxy).await;
    assert!(sent.elapsed() >= Duration::from_millis(300));
    assert_eq!(st.client_to_upstream.datagrams_forwarded, 1);
    wait_stats("echo received", &proxy, |s| {
        s.upstream_to_client.datagrams_received == 1
    })
    .await;
    let st = quiesced("echo forwarded", &proxy).await;
    assert!(sent.elapsed() >= Duration::from_millis(600));
    assert_eq!(st.upstream_to_client.datagrams_forwarded, 1);
    within("udp recv", client.recv(&mut buf)).await.unwrap();

    // A datagram due in 5 s is still held after a 20 ms wait; shutdown discards it.
    proxy.set_impairment(delay(5000.0));
    within("udp send", client.send(b"late")).await.unwrap();
    wait_stats("datagram received", &proxy, |s| {
        s.client_to_upstream.datagrams_received == 2
    })
    .await;
    match proxy.quiesce(Duration::from_millis(20)).await {
        Err(ImpairError::Busy { held_n, .. }) => assert_eq!(held_n, 1),
        other => panic!("expected Busy, got {other:?}"),
    }
    let st = within("shutdown", proxy.shutdown()).await;
    assert_eq!(st.client_to_upstream.datagrams_forwarded, 1);
}

#[tokio::test]
async fn invalid_configuration_is_rejected() {
    let upstream: SocketAddr = "127.0.0.1:9".parse().unwrap();
    for imp in [
        delay(-1.0),
        delay(f64::NAN),
        Impairment {
            jitter_ms: -2.0,
            ..Impairment::default()
        },
        Impairment {
            loss_frac: 1.5,
            ..Impairment::default()
        },
    ] {
        let r = within(
            "start",
            impair::start(ProxyConfig {
                listen: loopback0(),
                upstream,
                impairment: imp,
                blackouts: vec![],
                protocol: Protocol::Udp,
            }),
        )
        .await;
        assert!(matches!(r, Err(ImpairError::InvalidConfig(_))), "{imp:?}");
    }
    assert_eq!(
        "1.5:0.25".parse::<Blackout>().unwrap(),
        Blackout {
            at_s: 1.5,
            duration_s: 0.25
        }
    );
    for bad in ["", "1", "1:", ":2", "a:b", "-1:2", "1:-2", "1:2:3"] {
        assert!(bad.parse::<Blackout>().is_err(), "{bad:?} accepted");
    }
}

/// Runs the binary with `args`, returning (exit success, stdout, stderr).
fn run_bin(args: &[&str]) -> (bool, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_teleop-impair"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = match child.wait_timeout(STEP_TIMEOUT).unwrap() {
        Some(s) => s,
        None => {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("teleop-impair {args:?} did not exit");
        }
    };
    let out = child.wait_with_output().unwrap();
    (
        status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn binary_help_describes_flags() {
    let (ok, stdout, _) = run_bin(&["--help"]);
    assert!(ok);
    for flag in [
        "--listen",
        "--upstream",
        "--delay-ms",
        "--jitter-ms",
        "--loss",
        "--blackout",
        "--udp",
        "--seed",
    ] {
        assert!(stdout.contains(flag), "--help lacks {flag}:\n{stdout}");
    }
}

#[test]
fn binary_rejects_bad_arguments() {
    for args in [
        &["--delay-ms", "-5"][..],
        &["--delay-ms=-5"],
        &["--jitter-ms", "-1"],
        &["--delay-ms", "abc"],
        &["--loss", "1.5"],
        &["--loss", "-0.1"],
        &["--blackout", "5"],
        &["--blackout", "x:1"],
        &["--blackout", "1:-1"],
        &["--listen", "not-an-address"],
        &["--no-such-flag"],
    ] {
        let (ok, _, stderr) = run_bin(args);
        assert!(!ok, "{args:?} accepted");
        assert!(stderr.contains("error"), "{args:?}: unclear error {stderr}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn binary_proxies_with_delay() {
    let _timing = measuring().await;
    let (echo, _) = spawn_tcp_echo().await;
    let upstream = echo.to_string();
    let mut child = Command::new(env!("CARGO_BIN_EXE_teleop-impair"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--upstream",
            &upstream,
            "--delay-ms",
            "10",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = tokio::task::spawn_blocking(move || rx.recv_timeout(STEP_TIMEOUT))
        .await
        .unwrap();
    let result = async {
        let addr: SocketAddr = line.unwrap().trim().parse().unwrap();
        let mut s = connect(addr).await;
        tcp_median_rtt_ms(&mut s).await
    };
    let rtt = within("binary rtt", result).await;
    child.kill().unwrap();
    child.wait().unwrap();
    assert_rtt("binary --delay-ms 10", rtt, 20.0);
}
