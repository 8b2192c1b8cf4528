//! The UDP side of the proxy: one session, datagrams received on the async runtime, each
//! direction a release thread over a delay queue (jitter can reorder, loss drops).

use std::cmp::{self, Reverse};
use std::collections::BinaryHeap;
use std::io::{self};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::Instant;

use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio::task::JoinHandle as TokioJoinHandle;
use tracing::{debug, info};

use super::*;

/// A datagram waiting in a delay queue, ordered by release time, then arrival.
#[derive(Debug)]
struct Pending {
    release: Instant,
    /// Arrival order (unique).
    seq: u64,
    /// Where it goes; `None`: the connected upstream socket.
    dst: Option<SocketAddr>,
    data: Vec<u8>,
    /// Given back when the datagram is sent or dropped.
    _held: HeldToken,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.release, self.seq) == (other.release, other.seq)
    }
}

impl Eq for Pending {}

impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Pending {
    fn cmp(&self, other: &Self) -> cmp::Ordering {
        (self.release, self.seq).cmp(&(other.release, other.seq))
    }
}

/// Binds the UDP sockets and starts the two release threads; returns the
/// listen address and the proxy task.
pub(super) fn start_udp(
    cfg: &ProxyConfig,
    shared: &Arc<Shared>,
    shutdown_rx: watch::Receiver<bool>,
) -> Result<(SocketAddr, TokioJoinHandle<()>), ImpairError> {
    let bind = |addr: SocketAddr| -> Result<std::net::UdpSocket, ImpairError> {
        let sock =
            std::net::UdpSocket::bind(addr).map_err(|source| ImpairError::Bind { addr, source })?;
        sock.set_nonblocking(true)?;
        Ok(sock)
    };
    let client_std = bind(cfg.listen)?;
    let local_addr = client_std.local_addr()?;
    let upstream_std = bind(SocketAddr::new(local_ip_for(cfg.upstream.ip()), 0))?;
    upstream_std.connect(cfg.upstream)?;
    // The async task receives on one handle; the release threads send on a
    // clone of the same socket (non-blocking, see `send_datagram`).
    let c2u_out = upstream_std.try_clone()?;
    let u2c_out = client_std.try_clone()?;
    let client_sock = UdpSocket::from_std(client_std)?;
    let upstream_sock = UdpSocket::from_std(upstream_std)?;

    let (c2u_tx, c2u_rx) = std::sync::mpsc::channel::<Reverse<Pending>>();
    let (u2c_tx, u2c_rx) = std::sync::mpsc::channel::<Reverse<Pending>>();
    let s = Arc::clone(shared);
    let c2u_thread = spawn_thread("impair-udp-c2u".to_owned(), move || {
        udp_releaser(&c2u_rx, &c2u_out, &s, Direction::ClientToUpstream);
    })?;
    let s = Arc::clone(shared);
    // If this spawn fails, dropping `c2u_tx` ends the first thread.
    let u2c_thread = spawn_thread("impair-udp-u2c".to_owned(), move || {
        udp_releaser(&u2c_rx, &u2c_out, &s, Direction::UpstreamToClient);
    })?;
    let task = tokio::spawn(run_udp(
        UdpSockets {
            client: client_sock,
            upstream: upstream_sock,
            to_upstream: c2u_tx,
            to_client: u2c_tx,
        },
        Arc::clone(shared),
        shutdown_rx,
        vec![c2u_thread, u2c_thread],
    ));
    Ok((local_addr, task))
}

/// The receiving sockets and the queues of the release threads.
#[derive(Debug)]
struct UdpSockets {
    client: UdpSocket,
    upstream: UdpSocket,
    to_upstream: Sender<Reverse<Pending>>,
    to_client: Sender<Reverse<Pending>>,
}

async fn run_udp(
    socks: UdpSockets,
    shared: Arc<Shared>,
    mut shutdown_rx: watch::Receiver<bool>,
    threads: Vec<JoinHandle<()>>,
) {
    let UdpSockets {
        client: client_sock,
        upstream: upstream_sock,
        to_upstream,
        to_client,
    } = socks;
    let seed = shared.impairment().seed;
    let mut sched_c2u = Scheduler::new(seed, salt(0, Direction::ClientToUpstream));
    let mut sched_u2c = Scheduler::new(seed, salt(0, Direction::UpstreamToClient));
    let mut seq: u64 = 0;
    let mut client: Option<SocketAddr> = None;
    let mut buf_c = vec![0u8; UDP_BUFFER_BYTES];
    let mut buf_u = vec![0u8; UDP_BUFFER_BYTES];
    let counters = &shared.counters;
    loop {
        tokio::select! {
            changed = shutdown_rx.changed() => {
                if changed.is_err() || *shutdown_rx.borrow() {
                    break;
                }
            }
            r = client_sock.recv_from(&mut buf_c) => match r {
                Ok((n, src)) => {
                    match client {
                        None => {
                            info!(%src, "udp client session established");
                            client = Some(src);
                        }
                        Some(c) if c != src => {
                            counters.foreign_datagrams_ignored.fetch_add(1, Ordering::Relaxed);
                            debug!(%src, client = %c, "ignoring datagram from second client");
                            continue;
                        }
                        Some(_) => {}
                    }
                    let held = counters.held.take();
                    let dc = counters.dir(Direction::ClientToUpstream);
                    dc.datagrams_received.fetch_add(1, Ordering::Relaxed);
                    add(&dc.bytes_received, n);
                    let out = UdpQueue { tx: &to_upstream, dst: None };
                    let sched = &mut sched_c2u;
                    schedule_datagram(&shared, sched, &out, &mut seq, dc, (&buf_c[..n], held));
                }
                Err(e) => debug!(error = %e, "udp recv from client failed"),
            },
            r = upstream_sock.recv(&mut buf_u) => match r {
                Ok(n) => {
                    let held = counters.held.take();
                    let dc = counters.dir(Direction::UpstreamToClient);
                    dc.datagrams_received.fetch_add(1, Ordering::Relaxed);
                    add(&dc.bytes_received, n);
                    let Some(dst) = client else {
                        dc.datagrams_dropped.fetch_add(1, Ordering::Relaxed);
                        debug!("dropping upstream datagram: no client yet");
                        drop(held);
                        continue;
                    };
                    let out = UdpQueue { tx: &to_client, dst: Some(dst) };
                    let sched = &mut sched_u2c;
                    schedule_datagram(&shared, sched, &out, &mut seq, dc, (&buf_u[..n], held));
                }
                // E.g. ECONNREFUSED reported via ICMP when upstream is not up yet.
                Err(e) => debug!(error = %e, "udp recv from upstream failed"),
            },
        }
    }
    // Closing the queues ends the release threads (pending datagrams are dropped).
    drop((to_upstream, to_client));
    join_threads(threads).await;
}

/// Where a direction's scheduled datagrams go.
#[derive(Debug)]
struct UdpQueue<'a> {
    tx: &'a Sender<Reverse<Pending>>,
    dst: Option<SocketAddr>,
}

/// Applies blackout/loss to a received datagram (with its token of the held gauge) and
/// queues it if it survives.
fn schedule_datagram(
    shared: &Shared,
    sched: &mut Scheduler,
    out: &UdpQueue<'_>,
    seq: &mut u64,
    counters: &DirCounters,
    (data, held): (&[u8], HeldToken),
) {
    let arrival = Instant::now();
    let imp = shared.impairment();
    if shared.blackout_end(arrival).is_some() || sched.lose(&imp) {
        counters.datagrams_dropped.fetch_add(1, Ordering::Relaxed);
        drop(held);
        return;
    }
    let release = sched.release_time(&imp, shared, arrival, false);
    *seq += 1;
    let pending = Pending {
        release,
        seq: *seq,
        dst: out.dst,
        data: data.to_vec(),
        _held: held,
    };
    if let Err(unsent) = out.tx.send(Reverse(pending)) {
        counters.datagrams_dropped.fetch_add(1, Ordering::Relaxed);
        // Given back after the drop is counted.
        drop(unsent);
    }
}

/// Release thread of one UDP direction: holds the delay queue (a heap, so
/// jittered datagrams may overtake each other) and sends each datagram at its
/// release time, dropping those due during a blackout. Ends when the queue's
/// sender is dropped.
fn udp_releaser(
    rx: &Receiver<Reverse<Pending>>,
    sock: &std::net::UdpSocket,
    shared: &Shared,
    dir: Direction,
) {
    let counters = shared.counters.dir(dir);
    let mut queue: BinaryHeap<Reverse<Pending>> = BinaryHeap::new();
    loop {
        loop {
            match rx.try_recv() {
                Ok(p) => queue.push(p),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => return,
            }
        }
        let Some(next) = queue.peek().map(|Reverse(p)| p.release) else {
            match rx.recv() {
                Ok(p) => queue.push(p),
                Err(_) => return,
            }
            continue;
        };
        let now = Instant::now();
        if now + SPIN_MARGIN < next {
            match rx.recv_timeout(next - now - SPIN_MARGIN) {
                Ok(p) => queue.push(p),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return,
            }
            continue;
        }
        spin_until(next);
        let now = Instant::now();
        let blacked_out = shared.blackout_end(now).is_some();
        // Each datagram's token is given back as `p` drops, after its fate is counted.
        while let Some(Reverse(p)) = pop_due(&mut queue, now) {
            if blacked_out {
                counters.datagrams_dropped.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            match send_datagram(sock, &p.data, p.dst) {
                Ok(n) => {
                    counters.datagrams_forwarded.fetch_add(1, Ordering::Relaxed);
                    add(&counters.bytes_forwarded, n);
                }
                Err(e) => {
                    if e.kind() == io::ErrorKind::WouldBlock {
                        counters.datagrams_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    debug!(?dir, error = %e, "udp send failed");
                }
            }
        }
    }
}

/// Sends on a non-blocking socket, retrying for up to [`UDP_SEND_RETRY`] while
/// its send buffer is full.
fn send_datagram(
    sock: &std::net::UdpSocket,
    data: &[u8],
    dst: Option<SocketAddr>,
) -> io::Result<usize> {
    let give_up = Instant::now() + UDP_SEND_RETRY;
    loop {
        let r = match dst {
            Some(addr) => sock.send_to(data, addr),
            None => sock.send(data),
        };
        match r {
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
                ) && Instant::now() < give_up =>
            {
                std::thread::yield_now();
            }
            other => return other,
        }
    }
}

/// Pops the earliest datagram if it is due at `now`.
fn pop_due(queue: &mut BinaryHeap<Reverse<Pending>>, now: Instant) -> Option<Reverse<Pending>> {
    match queue.peek() {
        Some(Reverse(p)) if p.release <= now => queue.pop(),
        _ => None,
    }
}
