//! The proxy's traffic counters, and the gauge of what it holds: every chunk or datagram it
//! has received and not yet written, sent or dropped carries a [`HeldToken`], so a test can
//! wait until the proxy has let go of everything before it reads the counters.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use tokio::sync::Notify;

use super::Direction;

/// Traffic counters for one direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DirectionStats {
    /// Bytes read from the source side.
    pub bytes_received: u64,
    /// Bytes written to the destination side.
    pub bytes_forwarded: u64,
    /// UDP datagrams received from the source side (0 on TCP).
    pub datagrams_received: u64,
    /// UDP datagrams sent to the destination side (0 on TCP).
    pub datagrams_forwarded: u64,
    /// UDP datagrams dropped by loss or blackout (0 on TCP).
    pub datagrams_dropped: u64,
}

/// Snapshot of proxy counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ProxyStats {
    /// Client (listen side) to upstream.
    pub client_to_upstream: DirectionStats,
    /// Upstream to client.
    pub upstream_to_client: DirectionStats,
    /// TCP connections accepted (0 on UDP).
    pub connections_accepted: u64,
    /// UDP datagrams ignored because they came from a second client address.
    pub foreign_datagrams_ignored: u64,
}

/// Atomic counters for one direction.
#[derive(Debug, Default)]
pub(super) struct DirCounters {
    pub(super) bytes_received: AtomicU64,
    pub(super) bytes_forwarded: AtomicU64,
    pub(super) datagrams_received: AtomicU64,
    pub(super) datagrams_forwarded: AtomicU64,
    pub(super) datagrams_dropped: AtomicU64,
}

impl DirCounters {
    fn snapshot(&self) -> DirectionStats {
        DirectionStats {
            bytes_received: self.bytes_received.load(Ordering::Relaxed),
            bytes_forwarded: self.bytes_forwarded.load(Ordering::Relaxed),
            datagrams_received: self.datagrams_received.load(Ordering::Relaxed),
            datagrams_forwarded: self.datagrams_forwarded.load(Ordering::Relaxed),
            datagrams_dropped: self.datagrams_dropped.load(Ordering::Relaxed),
        }
    }
}

/// Adds `n` to `counter`.
pub(super) fn add(counter: &AtomicU64, n: usize) {
    counter.fetch_add(u64::try_from(n).unwrap_or(u64::MAX), Ordering::Relaxed);
}

/// Every counter of a proxy, and the gauge of what it holds.
#[derive(Debug, Default)]
pub(super) struct Counters {
    pub(super) c2u: DirCounters,
    pub(super) u2c: DirCounters,
    pub(super) connections_accepted: AtomicU64,
    pub(super) foreign_datagrams_ignored: AtomicU64,
    /// The chunks and datagrams received and not yet let go of.
    pub(super) held: Arc<Held>,
}

impl Counters {
    pub(super) fn snapshot(&self) -> ProxyStats {
        ProxyStats {
            client_to_upstream: self.c2u.snapshot(),
            upstream_to_client: self.u2c.snapshot(),
            connections_accepted: self.connections_accepted.load(Ordering::Relaxed),
            foreign_datagrams_ignored: self.foreign_datagrams_ignored.load(Ordering::Relaxed),
        }
    }

    pub(super) fn dir(&self, dir: Direction) -> &DirCounters {
        match dir {
            Direction::ClientToUpstream => &self.c2u,
            Direction::UpstreamToClient => &self.u2c,
        }
    }
}

/// How many chunks (TCP) and datagrams (UDP) the proxy holds: taken (a [`HeldToken`]) before
/// the receive is counted, given back when the token drops, after the write, send or drop
/// has been counted. So once it reads zero every counter bumped for what was received is
/// final, whichever way the data left (written, sent, dropped, a failed send, a queue
/// discarded at teardown).
#[derive(Debug, Default)]
pub(super) struct Held {
    n: AtomicU64,
    /// Woken when `n` falls to zero.
    idle: Notify,
}

impl Held {
    /// One more chunk or datagram held, until the token drops.
    pub(super) fn take(self: &Arc<Self>) -> HeldToken {
        self.n.fetch_add(1, Ordering::AcqRel);
        HeldToken(Arc::clone(self))
    }

    /// How many are held now.
    pub(super) fn count(&self) -> u64 {
        self.n.load(Ordering::Acquire)
    }

    /// Returns once nothing is held (at once if nothing is). Unbounded: the caller bounds it.
    pub(super) async fn until_idle(&self) {
        loop {
            // Registered before the count is read, so a fall to zero after the read wakes it.
            let mut notified = std::pin::pin!(self.idle.notified());
            notified.as_mut().enable();
            if self.count() == 0 {
                return;
            }
            notified.await;
        }
    }
}

/// A chunk or datagram the proxy holds; dropping it gives it back.
#[derive(Debug)]
pub(super) struct HeldToken(Arc<Held>);

impl Drop for HeldToken {
    fn drop(&mut self) {
        // AcqRel: the counters bumped before this drop are visible to whoever reads zero.
        if self.0.n.fetch_sub(1, Ordering::AcqRel) == 1 {
            self.0.idle.notify_waiters();
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    #[tokio::test]
    async fn until_idle_returns_once_the_last_token_drops() {
        let held = Arc::new(Held::default());
        within(held.until_idle()).await;
        let (a, b) = (held.take(), held.take());
        assert_eq!(held.count(), 2);
        let waiter = tokio::spawn({
            let held = Arc::clone(&held);
            async move { held.until_idle().await }
        });
        drop(a);
        assert_eq!(held.count(), 1);
        // The waiter is still waiting: one token is out.
        let still = tokio::time::timeout(Duration::from_millis(20), held.until_idle()).await;
        assert!(still.is_err());
        std::thread::spawn(move || drop(b)).join().unwrap();
        within(waiter).await.unwrap();
        assert_eq!(held.count(), 0);
    }

    async fn within<F: std::future::Future>(fut: F) -> F::Output {
        tokio::time::timeout(Duration::from_secs(10), fut)
            .await
            .expect("timed out")
    }
}
