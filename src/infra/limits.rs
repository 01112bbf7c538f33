//! Connection caps: how many connections a listener holds at once, in all and per client
//! address, so that one station (or one misbehaving host) cannot take every slot; and the
//! accept loop every TCP listener runs with them.

use std::collections::{BTreeMap, HashMap};
use std::future::Future;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};

use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio_util::sync::CancellationToken;

/// Counts a listener's open connections; a [`Slot`] is held while one is open.
/// Authenticated connections (or every connection where no token is asked) count against
/// the caps in all and per address; connections that have not yet presented a token have
/// an allowance of their own, so they never take a slot a station needs, and when that
/// allowance is full the oldest of them is closed to make room (a silent or junk client
/// cannot hold it against a station that authenticates at once).
#[derive(Debug, Clone)]
pub struct ConnectionLimit {
    inner: Arc<Mutex<Counts>>,
    max_total: usize,
    max_per_address: usize,
    max_pending: usize,
    max_pending_per_address: usize,
}

#[derive(Debug, Default)]
struct Counts {
    total: usize,
    by_address: HashMap<IpAddr, usize>,
    /// Connections not yet authenticated, oldest first.
    pending: BTreeMap<u64, Pending>,
    next_pending: u64,
}

#[derive(Debug)]
struct Pending {
    address: IpAddr,
    evict: CancellationToken,
}

/// Why a connection was not admitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum CapReached {
    Total,
    PerAddress,
    /// Closed before it authenticated, to make room for a newer unauthenticated one.
    Evicted,
}

impl CapReached {
    pub(crate) fn reason(self) -> &'static str {
        match self {
            CapReached::Total => "too many connections",
            CapReached::PerAddress => "too many connections from this address",
            CapReached::Evicted => "too many unauthenticated connections: closed unauthenticated",
        }
    }
}

/// An admitted connection; dropping it frees the slot.
#[derive(Debug)]
pub(crate) struct Slot {
    limit: ConnectionLimit,
    address: IpAddr,
    /// `Some` while the connection has not authenticated: its place in the allowance
    /// and the token that closes it when evicted.
    pending: Option<(u64, CancellationToken)>,
}

impl ConnectionLimit {
    /// Caps for connections that need no token (or have presented one); the allowance
    /// for unauthenticated ones defaults to the same per address and in all.
    pub fn new(max_total: usize, max_per_address: usize) -> ConnectionLimit {
        ConnectionLimit {
            inner: Arc::default(),
            max_total,
            max_per_address,
            max_pending: max_total,
            max_pending_per_address: max_per_address,
        }
    }

    /// The allowance for connections that have not authenticated yet.
    pub(crate) fn with_unauthenticated(
        mut self,
        max: usize,
        max_per_address: usize,
    ) -> ConnectionLimit {
        self.max_pending = max.max(1);
        self.max_pending_per_address = max_per_address.max(1);
        self
    }

    fn counts(&self) -> std::sync::MutexGuard<'_, Counts> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub(crate) fn admit(&self, address: IpAddr) -> Result<Slot, CapReached> {
        let mut c = self.counts();
        self.take(&mut c, address)?;
        Ok(Slot {
            limit: self.clone(),
            address,
            pending: None,
        })
    }

    fn take(&self, c: &mut Counts, address: IpAddr) -> Result<(), CapReached> {
        if c.total >= self.max_total {
            return Err(CapReached::Total);
        }
        let n = c.by_address.entry(address).or_insert(0);
        if *n >= self.max_per_address {
            return Err(CapReached::PerAddress);
        }
        *n += 1;
        c.total += 1;
        Ok(())
    }

    /// Admits a connection that must authenticate first, within the unauthenticated
    /// allowance: when that is full (in all or for this address), its oldest connection
    /// is evicted (told to close) to make room.
    pub(crate) fn admit_unauthenticated(&self, address: IpAddr) -> Slot {
        let mut c = self.counts();
        let same: Vec<u64> = c
            .pending
            .iter()
            .filter(|(_, p)| p.address == address)
            .map(|(seq, _)| *seq)
            .collect();
        let evict = if same.len() >= self.max_pending_per_address {
            same.first().copied()
        } else if c.pending.len() >= self.max_pending {
            c.pending.keys().next().copied()
        } else {
            None
        };
        if let Some(p) = evict.and_then(|seq| c.pending.remove(&seq)) {
            p.evict.cancel();
        }
        let seq = c.next_pending;
        c.next_pending += 1;
        let token = CancellationToken::new();
        c.pending.insert(
            seq,
            Pending {
                address,
                evict: token.clone(),
            },
        );
        Slot {
            limit: self.clone(),
            address,
            pending: Some((seq, token)),
        }
    }

    /// Connections open: authenticated (or needing no token), and not yet authenticated.
    pub(crate) fn open(&self) -> usize {
        let c = self.counts();
        c.total + c.pending.len()
    }
}

impl Slot {
    /// Resolves when this unauthenticated connection was evicted; never for one that
    /// needs no token or has authenticated.
    pub(crate) async fn evicted(&self) {
        match &self.pending {
            Some((_, token)) => token.cancelled().await,
            None => std::future::pending().await,
        }
    }

    /// The connection authenticated: it leaves the allowance and takes a slot under the
    /// caps in all and per address (which count authenticated connections only).
    pub(crate) fn authenticate(&mut self) -> Result<(), CapReached> {
        let Some((seq, _)) = self.pending else {
            return Ok(());
        };
        let mut c = self.limit.counts();
        if !c.pending.contains_key(&seq) {
            return Err(CapReached::Evicted);
        }
        self.limit.take(&mut c, self.address)?;
        c.pending.remove(&seq);
        self.pending = None;
        Ok(())
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut c = self.limit.counts();
        if let Some((seq, _)) = self.pending {
            c.pending.remove(&seq);
            return;
        }
        c.total -= 1;
        if let Some(n) = c.by_address.get_mut(&self.address) {
            *n -= 1;
            if *n == 0 {
                c.by_address.remove(&self.address);
            }
        }
    }
}

const ACCEPT_BACKOFF_MIN: std::time::Duration = std::time::Duration::from_millis(10);
const ACCEPT_BACKOFF_MAX: std::time::Duration = std::time::Duration::from_secs(1);

/// Accepts on `listener` until shutdown. An admitted connection runs `handle` on its own
/// task with its slot, held until it ends; a refused one gets `refusal` (when given) and
/// is closed. While `must_authenticate()` (read at each accept, so a reload applies) a
/// connection is admitted within the unauthenticated allowance, and takes a slot under
/// the caps only when its handler calls [`Slot::authenticate`]. On shutdown the loop
/// waits for every connection task to end.
pub(crate) async fn accept_loop<H, F>(
    listener: TcpListener,
    limit: ConnectionLimit,
    what: &'static str,
    refusal: Option<fn(CapReached) -> String>,
    must_authenticate: impl Fn() -> bool,
    shutdown: CancellationToken,
    handle: H,
) where
    H: Fn(TcpStream, SocketAddr, Slot) -> F,
    F: Future<Output = ()> + Send + 'static,
{
    let tracker = tokio_util::task::TaskTracker::new();
    // After an accept error (out of file descriptors, say) the loop waits before the next
    // try, doubling up to a second, so it does not spin on a condition that persists.
    let mut backoff = ACCEPT_BACKOFF_MIN;
    loop {
        let (mut stream, peer) = tokio::select! {
            _ = shutdown.cancelled() => break,
            accepted = listener.accept() => match accepted {
                Ok(a) => {
                    backoff = ACCEPT_BACKOFF_MIN;
                    a
                }
                Err(e) => {
                    tracing::warn!(error = %e, listener = what, retry_in = ?backoff, "accept");
                    tokio::select! {
                        _ = shutdown.cancelled() => break,
                        _ = tokio::time::sleep(backoff) => {}
                    }
                    backoff = (backoff * 2).min(ACCEPT_BACKOFF_MAX);
                    continue;
                }
            },
        };
        let admitted = if must_authenticate() {
            Ok(limit.admit_unauthenticated(peer.ip()))
        } else {
            limit.admit(peer.ip())
        };
        match admitted {
            Ok(slot) => {
                tracker.spawn(handle(stream, peer, slot));
            }
            Err(refused) => {
                tracing::warn!(%peer, listener = what, reason = refused.reason(), "connection refused");
                if let Some(reply) = refusal {
                    let _ = stream.write_all(reply(refused).as_bytes()).await;
                }
            }
        }
    }
    tracker.close();
    tracker.wait().await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn caps_in_all_and_per_address() {
        let l = ConnectionLimit::new(3, 2);
        let a: IpAddr = "10.0.0.1".parse().unwrap();
        let b: IpAddr = "10.0.0.2".parse().unwrap();
        let a1 = l.admit(a).unwrap();
        let _a2 = l.admit(a).unwrap();
        assert_eq!(l.admit(a).unwrap_err(), CapReached::PerAddress);
        let _b1 = l.admit(b).unwrap();
        assert_eq!(l.admit(b).unwrap_err(), CapReached::Total);
        drop(a1);
        assert_eq!(l.open(), 2);
        assert!(l.admit(a).is_ok());
    }

    #[test]
    fn unauthenticated_connections_never_take_a_stations_slot() {
        let l = ConnectionLimit::new(8, 2).with_unauthenticated(2, 2);
        let a: IpAddr = "10.0.0.1".parse().unwrap();
        let b: IpAddr = "10.0.0.2".parse().unwrap();
        // Junk from a's address fills its allowance: the oldest is evicted for each new.
        let j1 = l.admit_unauthenticated(a);
        let j2 = l.admit_unauthenticated(a);
        let j3 = l.admit_unauthenticated(a);
        assert!(
            j1.pending.as_ref().unwrap().1.is_cancelled(),
            "oldest evicted"
        );
        assert!(!j2.pending.as_ref().unwrap().1.is_cancelled());
        // A station from the same address connects and authenticates: it evicts the
        // oldest junk and takes one of the address's two authenticated slots.
        let mut station = l.admit_unauthenticated(a);
        assert!(j2.pending.as_ref().unwrap().1.is_cancelled());
        station.authenticate().unwrap();
        let mut second = l.admit_unauthenticated(a);
        second.authenticate().unwrap();
        // The per-address cap counts authenticated connections only.
        let mut third = l.admit_unauthenticated(a);
        assert_eq!(third.authenticate().unwrap_err(), CapReached::PerAddress);
        // The allowance in all: another address's connection evicts the oldest overall.
        let _b1 = l.admit_unauthenticated(b);
        assert!(j3.pending.as_ref().unwrap().1.is_cancelled());
        // An evicted connection cannot authenticate.
        let mut j1 = j1;
        assert_eq!(j1.authenticate().unwrap_err(), CapReached::Evicted);
        drop((station, second));
        assert!(l.admit(a).is_ok());
    }
}
