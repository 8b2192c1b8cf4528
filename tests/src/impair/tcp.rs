//! The TCP side of the proxy: one upstream connection per accepted one, each direction a
//! blocking reader and a release/writer thread with an ordered delay queue.

use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender};
use std::sync::{Arc, Weak};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio::task::JoinSet;
use tracing::{debug, warn};

use super::*;

pub(super) async fn run_tcp(
    listener: TcpListener,
    upstream: SocketAddr,
    shared: Arc<Shared>,
    mut shutdown_rx: watch::Receiver<bool>,
) {
    // Dropping `conns` (e.g. when the runtime drops this task) tears every
    // connection down, so no thread outlives the proxy for long.
    let mut conns = TcpConns::default();
    let mut connecting = JoinSet::new();
    let mut next_conn_id: u64 = 0;
    loop {
        tokio::select! {
            changed = shutdown_rx.changed() => {
                if changed.is_err() || *shutdown_rx.borrow() {
                    break;
                }
            }
            accepted = listener.accept() => match accepted {
                Ok((client, peer)) => {
                    shared.counters.connections_accepted.fetch_add(1, Ordering::Relaxed);
                    let conn_id = next_conn_id;
                    next_conn_id += 1;
                    debug!(conn_id, %peer, "accepted connection");
                    connecting.spawn(connect_upstream(client, upstream, conn_id));
                }
                Err(e) => {
                    warn!(error = %e, "accept failed");
                    // Avoid a hot loop on persistent errors (e.g. fd exhaustion).
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
            },
            Some(joined) = connecting.join_next(), if !connecting.is_empty() => match joined {
                Ok(Some((client, server, conn_id))) => conns.start(client, server, &shared, conn_id),
                Ok(None) => {}
                Err(e) => warn!(error = %e, "upstream connect task failed"),
            },
        }
    }
    drop(listener);
    connecting.shutdown().await;
    join_threads(conns.stop_all()).await;
}

/// Connects to upstream for an accepted client and turns both sockets into
/// blocking std sockets for the connection's threads. `None` (closing the
/// client) if upstream cannot be reached.
async fn connect_upstream(
    client: TcpStream,
    upstream: SocketAddr,
    conn_id: u64,
) -> Option<(std::net::TcpStream, std::net::TcpStream, u64)> {
    let server = match TcpStream::connect(upstream).await {
        Ok(s) => s,
        Err(e) => {
            warn!(conn_id, %upstream, error = %e, "upstream connect failed; closing client");
            return None;
        }
    };
    let to_std = |s: TcpStream| -> io::Result<std::net::TcpStream> {
        s.set_nodelay(true)?;
        let s = s.into_std()?;
        s.set_nonblocking(false)?;
        Ok(s)
    };
    match (to_std(client), to_std(server)) {
        (Ok(c), Ok(s)) => Some((c, s, conn_id)),
        (Err(e), _) | (_, Err(e)) => {
            warn!(conn_id, error = %e, "socket setup failed; closing connection");
            None
        }
    }
}

/// The two sockets of one proxied connection, shared by its four threads.
#[derive(Debug)]
struct ConnLink {
    conn_id: u64,
    client: std::net::TcpStream,
    server: std::net::TcpStream,
    stop: StopSignal,
}

impl ConnLink {
    /// Socket a direction reads from.
    fn src(&self, dir: Direction) -> &std::net::TcpStream {
        match dir {
            Direction::ClientToUpstream => &self.client,
            Direction::UpstreamToClient => &self.server,
        }
    }

    /// Socket a direction writes to.
    fn dst(&self, dir: Direction) -> &std::net::TcpStream {
        match dir {
            Direction::ClientToUpstream => &self.server,
            Direction::UpstreamToClient => &self.client,
        }
    }

    /// Stops both directions and shuts both sockets down, which wakes any
    /// thread blocked in a read or write on them.
    fn tear_down(&self) {
        self.stop.stop();
        for s in [&self.client, &self.server] {
            // NotConnected just means the peer is already gone.
            let _ = s.shutdown(Shutdown::Both);
        }
    }
}

/// A connection's link (weak: the threads own it, so the sockets close when
/// the last thread ends) and its threads.
#[derive(Debug)]
struct TcpConn {
    link: Weak<ConnLink>,
    threads: Vec<JoinHandle<()>>,
}

/// The live connections of a TCP proxy. Dropping it tears them all down.
#[derive(Debug, Default)]
struct TcpConns {
    conns: Vec<TcpConn>,
}

impl TcpConns {
    /// Starts the reader and writer threads of both directions.
    fn start(
        &mut self,
        client: std::net::TcpStream,
        server: std::net::TcpStream,
        shared: &Arc<Shared>,
        conn_id: u64,
    ) {
        self.prune();
        let link = Arc::new(ConnLink {
            conn_id,
            client,
            server,
            stop: StopSignal::default(),
        });
        let mut threads = Vec::with_capacity(4);
        let mut spawn_all = || -> io::Result<()> {
            for (dir, tag) in [
                (Direction::ClientToUpstream, "c2u"),
                (Direction::UpstreamToClient, "u2c"),
            ] {
                let (tx, rx) = std::sync::mpsc::sync_channel::<Chunk>(TCP_QUEUE_CHUNKS);
                let (l, s) = (Arc::clone(&link), Arc::clone(shared));
                threads.push(spawn_thread(
                    format!("impair-{conn_id}-{tag}-rd"),
                    move || {
                        tcp_reader(&l, &s, dir, &tx);
                    },
                )?);
                let (l, s) = (Arc::clone(&link), Arc::clone(shared));
                threads.push(spawn_thread(
                    format!("impair-{conn_id}-{tag}-wr"),
                    move || {
                        tcp_writer(&l, &s, dir, &rx);
                    },
                )?);
            }
            Ok(())
        };
        if let Err(e) = spawn_all() {
            warn!(conn_id, error = %e, "cannot start connection threads; closing connection");
            link.tear_down();
        }
        self.conns.push(TcpConn {
            link: Arc::downgrade(&link),
            threads,
        });
    }

    /// Forgets connections whose threads have all ended.
    fn prune(&mut self) {
        self.conns
            .retain(|c| c.threads.iter().any(|t| !t.is_finished()));
    }

    /// Tears every connection down and returns their threads to be joined.
    fn stop_all(&mut self) -> Vec<JoinHandle<()>> {
        let conns = std::mem::take(&mut self.conns);
        let mut threads = Vec::new();
        for c in conns {
            if let Some(link) = c.link.upgrade() {
                link.tear_down();
            }
            threads.extend(c.threads);
        }
        threads
    }
}

impl Drop for TcpConns {
    fn drop(&mut self) {
        for c in &self.conns {
            if let Some(link) = c.link.upgrade() {
                link.tear_down();
            }
        }
    }
}

/// A chunk of stream data with its release time.
#[derive(Debug)]
struct Chunk {
    release: Instant,
    data: Vec<u8>,
    /// Given back when the chunk is written or discarded (dropped with its queue).
    _held: HeldToken,
}

/// Reads one direction and queues timestamped chunks for its writer. Ends on
/// EOF (dropping `tx` lets the writer flush and half-close) or on error
/// (tearing the connection down).
fn tcp_reader(link: &ConnLink, shared: &Shared, dir: Direction, tx: &SyncSender<Chunk>) {
    let conn_id = link.conn_id;
    let mut sched = Scheduler::new(shared.impairment().seed, salt(conn_id, dir));
    let mut buf = vec![0u8; TCP_READ_CHUNK_BYTES];
    let mut src = link.src(dir);
    loop {
        let n = match src.read(&mut buf) {
            Ok(0) => {
                debug!(conn_id, ?dir, "eof");
                return;
            }
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => {
                debug!(conn_id, ?dir, error = %e, "read failed; closing connection");
                link.tear_down();
                return;
            }
        };
        let arrival = Instant::now();
        let imp = shared.impairment();
        let release = sched.release_time(&imp, shared, arrival, true);
        let held = shared.counters.held.take();
        add(&shared.counters.dir(dir).bytes_received, n);
        let chunk = Chunk {
            release,
            data: buf[..n].to_vec(),
            _held: held,
        };
        // Blocks when the queue is full (back-pressure); fails once the
        // writer has ended.
        if tx.send(chunk).is_err() {
            return;
        }
    }
}

/// Writes one direction's chunks at their release times (holding them while
/// a blackout lasts); on EOF, half-closes the destination once everything is
/// written. A write error tears the connection down.
fn tcp_writer(link: &ConnLink, shared: &Shared, dir: Direction, rx: &Receiver<Chunk>) {
    let conn_id = link.conn_id;
    let mut dst = link.dst(dir);
    while let Ok(chunk) = rx.recv() {
        if !link.stop.sleep_until(chunk.release) || !shared.wait_out_blackout(&link.stop) {
            return;
        }
        if let Err(e) = dst.write_all(&chunk.data) {
            debug!(conn_id, ?dir, error = %e, "write failed; closing connection");
            link.tear_down();
            return;
        }
        add(&shared.counters.dir(dir).bytes_forwarded, chunk.data.len());
        // `chunk` drops here, after its write is counted.
    }
    if !link.stop.is_stopped()
        && let Err(e) = dst.shutdown(Shutdown::Write)
    {
        debug!(conn_id, ?dir, error = %e, "half-close failed");
    }
}
