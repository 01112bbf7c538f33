//! Connection caps: how many connections a listener holds at once, in all and per client
//! address, so that one station (or one misbehaving host) cannot take every slot; and the
//! accept loop every TCP listener runs with them.

use std::collections::HashMap;
use std::future::Future;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};

use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio_util::sync::CancellationToken;

/// Counts a listener's open connections; a [`Slot`] is held while one is open.
#[derive(Debug, Clone)]
pub struct ConnectionLimit {
    inner: Arc<Mutex<Counts>>,
    max_total: usize,
    max_per_address: usize,
}

#[derive(Debug, Default)]
struct Counts {
    total: usize,
    by_address: HashMap<IpAddr, usize>,
}

/// Why a connection was not admitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CapReached {
    Total,
    PerAddress,
}

impl CapReached {
    pub fn reason(self) -> &'static str {
        match self {
            CapReached::Total => "too many connections",
            CapReached::PerAddress => "too many connections from this address",
        }
    }
}

/// An admitted connection; dropping it frees the slot.
#[derive(Debug)]
pub struct Slot {
    limit: ConnectionLimit,
    address: IpAddr,
}

impl ConnectionLimit {
    pub fn new(max_total: usize, max_per_address: usize) -> ConnectionLimit {
        ConnectionLimit {
            inner: Arc::default(),
            max_total,
            max_per_address,
        }
    }

    pub fn admit(&self, address: IpAddr) -> Result<Slot, CapReached> {
        let mut c = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        if c.total >= self.max_total {
            return Err(CapReached::Total);
        }
        let n = c.by_address.entry(address).or_insert(0);
        if *n >= self.max_per_address {
            return Err(CapReached::PerAddress);
        }
        *n += 1;
        c.total += 1;
        Ok(Slot {
            limit: self.clone(),
            address,
        })
    }

    pub fn open(&self) -> usize {
        self.inner.lock().unwrap_or_else(|p| p.into_inner()).total
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut c = self.limit.inner.lock().unwrap_or_else(|p| p.into_inner());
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
/// task, holding its slot until it ends; a refused one gets `refusal` (when given) and is
/// closed. On shutdown the loop waits for every connection task to end.
pub async fn accept_loop<H, F>(
    listener: TcpListener,
    limit: ConnectionLimit,
    what: &'static str,
    refusal: Option<fn(CapReached) -> String>,
    shutdown: CancellationToken,
    handle: H,
) where
    H: Fn(TcpStream, SocketAddr) -> F,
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
        match limit.admit(peer.ip()) {
            Ok(slot) => {
                let connection = handle(stream, peer);
                tracker.spawn(async move {
                    connection.await;
                    drop(slot);
                });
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
}
