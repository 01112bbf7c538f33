//! The ASTERIX listeners: UDP unicast, UDP multicast and TCP (back-to-back data blocks).
//! Over UDP nothing can push back: when the ingest queue is full the datagram's plots
//! are dropped and counted per radar (`udp_queue_full`). Over TCP the connection is
//! simply not read while the queue is full, as for NDJSON.

use std::net::SocketAddr;

use tokio::io::AsyncReadExt;
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio_util::sync::CancellationToken;

use super::{Decoded, Reemit};
use crate::asterix::DecodeError;
use crate::domain::RadarIdx;
use crate::infra::limits::{ConnectionLimit, accept_loop};
use crate::ingest::sink::{Batch, Sink};

/// Largest datagram read.
const MAX_DATAGRAM: usize = 65_536;

/// Decodes what a peer sent against the configuration and corrections in force.
fn decode(sink: &Sink, data: &[u8], peer: SocketAddr) -> Decoded {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    let corrections = sink
        .output()
        .filter(|p| p.forwards_cat048())
        .map(|_| sink.corrections());
    let live = sink.live();
    live.asterix.decode_from(
        &live.config,
        data,
        now,
        corrections.as_ref().map(|c| Reemit {
            biases: &c.biases,
            // Only where CAT048 is forwarded: no lock on the ingest path otherwise.
            forwarded: Some(sink.forwarded(now)),
        }),
        Some(peer.ip()),
    )
}

/// Counts and hands over what a datagram gave; `wait` blocks on a full queue (TCP),
/// otherwise its plots are dropped and counted (UDP).
async fn accept(sink: &Sink, d: Decoded, peer: SocketAddr, wait: bool) {
    let t = sink.telemetry();
    t.asterix("datagrams").inc();
    t.asterix("cat048_records").inc_by(d.records.cat048);
    t.asterix("cat034_records").inc_by(d.records.cat034);
    t.asterix("cat021_records").inc_by(d.records.cat021);
    t.asterix("cat063_records").inc_by(d.records.cat063);
    t.asterix("other_blocks").inc_by(d.other_blocks);
    t.asterix("cat048_copies_not_forwarded")
        .inc_by(d.copies_not_forwarded);
    let errors = t.asterix("decode_errors");
    for e in &d.errors {
        let n = errors.inc() + 1;
        sink.refuse(None, e.reason());
        // Logged at 1, 2, 4, 8, … errors: a broken feed cannot flood the log.
        if n.is_power_of_two() {
            tracing::warn!(%peer, error = %e, total = n, "ASTERIX block skipped");
        }
    }
    for u in &d.unused {
        sink.refuse(u.radar, u.reason);
    }
    for s in &d.service {
        sink.stations()
            .update(s.radar, |status| status.apply(&s.message, s.time_s));
    }
    for s in &d.sensor_status {
        sink.stations()
            .update(s.radar, |status| status.report(&s.message, s.time_s));
    }
    if !d.corrected.is_empty()
        && let Some(out) = sink.output()
    {
        out.send_cat048(&d.corrected);
    }
    if !d.references.is_empty() {
        // References are few and precious: wait for them even on UDP.
        sink.submit(Batch::References(d.references)).await;
    }
    if d.plots.is_empty() {
        return;
    }
    if wait {
        sink.submit(Batch::Plots(d.plots)).await;
        return;
    }
    let radars: Vec<RadarIdx> = d.plots.iter().map(|p| p.radar).collect();
    if !sink.try_submit(Batch::Plots(d.plots)) {
        for r in radars {
            sink.refuse(Some(r), "udp_queue_full");
        }
    }
}

/// Reads datagrams until shutdown, with a kernel receive buffer of `buffer_bytes` asked
/// for; the datagrams the kernel dropped on this socket (its buffer full) are read from
/// `/proc` every second into the `udp_kernel_drops` counter.
pub(crate) async fn serve_udp(
    socket: UdpSocket,
    sink: Sink,
    buffer_bytes: usize,
    shutdown: CancellationToken,
) {
    let sock = socket2::SockRef::from(&socket);
    if let Err(e) = sock.set_recv_buffer_size(buffer_bytes) {
        tracing::warn!(error = %e, buffer_bytes, "could not set the UDP receive buffer");
    }
    let granted = sock.recv_buffer_size().unwrap_or(0);
    tracing::info!(
        local = ?socket.local_addr().ok(),
        asked = buffer_bytes,
        granted,
        "ASTERIX udp receive buffer (the kernel caps it at net.core.rmem_max)"
    );
    let inode = kernel::socket_inode(&socket);
    let drops = sink.telemetry().asterix("udp_kernel_drops");
    let mut counted = inode.and_then(kernel::drops_of).unwrap_or(0);
    let mut poll = tokio::time::interval(std::time::Duration::from_secs(1));
    let mut buf = vec![0u8; MAX_DATAGRAM];
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = poll.tick() => {
                if let Some(now) = inode.and_then(kernel::drops_of) {
                    drops.inc_by(now.saturating_sub(counted));
                    counted = counted.max(now);
                }
            }
            received = socket.recv_from(&mut buf) => match received {
                Ok((n, peer)) => {
                    let decoded = decode(&sink, &buf[..n], peer);
                    accept(&sink, decoded, peer, false).await;
                }
                Err(e) => tracing::warn!(error = %e, "ASTERIX udp receive"),
            }
        }
    }
}

/// The kernel's own count of the datagrams it dropped for a socket (Linux `/proc`).
mod kernel {
    use std::os::fd::AsRawFd;

    /// The socket's inode, as `/proc/net/udp` names it.
    pub(super) fn socket_inode(socket: &tokio::net::UdpSocket) -> Option<u64> {
        let link = std::fs::read_link(format!("/proc/self/fd/{}", socket.as_raw_fd())).ok()?;
        link.to_str()?
            .strip_prefix("socket:[")?
            .strip_suffix(']')?
            .parse()
            .ok()
    }

    /// The `drops` column of the socket's line in `/proc/self/net/udp` or `udp6`.
    pub(super) fn drops_of(inode: u64) -> Option<u64> {
        ["/proc/self/net/udp", "/proc/self/net/udp6"]
            .iter()
            .filter_map(|f| std::fs::read_to_string(f).ok())
            .find_map(|table| drops_in(&table, inode))
    }

    /// Columns: sl local rem st tx:rx tr:when retrnsmt uid timeout inode ref pointer drops.
    pub(super) fn drops_in(table: &str, inode: u64) -> Option<u64> {
        table.lines().skip(1).find_map(|line| {
            let cols: Vec<&str> = line.split_whitespace().collect();
            (cols.get(9)?.parse::<u64>().ok()? == inode)
                .then(|| cols.get(12)?.parse().ok())
                .flatten()
        })
    }

    #[cfg(test)]
    mod tests {
        #[test]
        fn reads_the_drops_of_the_socket_by_inode() {
            let table = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode ref pointer drops
  1: 0100007F:1F90 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 4242 2 0000000000000000 17
  2: 0100007F:1F91 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 4343 2 0000000000000000 0";
            assert_eq!(super::drops_in(table, 4242), Some(17));
            assert_eq!(super::drops_in(table, 4343), Some(0));
            assert_eq!(super::drops_in(table, 1), None);
        }

        #[tokio::test]
        async fn a_bound_socket_is_found_with_no_drops() {
            let s = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
            let inode = super::socket_inode(&s).expect("an inode under /proc");
            assert_eq!(super::drops_of(inode), Some(0));
        }
    }
}

/// Binds a UDP socket joined to a multicast group on an interface.
pub fn bind_multicast(m: &crate::config::Multicast) -> std::io::Result<UdpSocket> {
    let socket = socket2::Socket::new(
        socket2::Domain::IPV4,
        socket2::Type::DGRAM,
        Some(socket2::Protocol::UDP),
    )?;
    // Several receivers on one host may listen to the same group.
    socket.set_reuse_address(true)?;
    socket.set_nonblocking(true)?;
    socket.bind(&SocketAddr::from((m.group, m.port)).into())?;
    socket.join_multicast_v4(&m.group, &m.interface)?;
    UdpSocket::from_std(socket.into())
}

/// Accepts ASTERIX TCP streams (back-to-back data blocks) until shutdown.
pub(crate) async fn serve_tcp(
    listener: TcpListener,
    sink: Sink,
    limit: ConnectionLimit,
    shutdown: CancellationToken,
) {
    let token = shutdown.clone();
    accept_loop(
        listener,
        limit,
        "asterix tcp",
        None,
        // ASTERIX carries no token: its sources are told apart by SAC/SIC.
        || false,
        shutdown,
        move |stream, peer, slot| {
            let (sink, token) = (sink.clone(), token.clone());
            async move {
                let _slot = slot;
                if let Err(e) = tcp_connection(stream, peer, &sink, token).await {
                    tracing::info!(%peer, error = %e, "ASTERIX tcp connection closed");
                }
            }
        },
    )
    .await;
}

async fn tcp_connection(
    mut stream: TcpStream,
    peer: SocketAddr,
    sink: &Sink,
    shutdown: CancellationToken,
) -> std::io::Result<()> {
    let idle = std::time::Duration::from_secs_f64(sink.config().server.tcp_idle_timeout_s);
    let mut buf: Vec<u8> = Vec::with_capacity(2 * MAX_DATAGRAM);
    loop {
        let whole = complete_blocks(&buf).map_err(|e| {
            // A stream cannot be resynchronised after a bad block length.
            sink.refuse(None, e.reason());
            std::io::Error::new(std::io::ErrorKind::InvalidData, e)
        })?;
        if whole > 0 {
            let decoded = decode(sink, &buf[..whole], peer);
            accept(sink, decoded, peer, true).await;
            buf.drain(..whole);
        }
        let start = buf.len();
        buf.resize(start + MAX_DATAGRAM, 0);
        let read = tokio::select! {
            _ = shutdown.cancelled() => return Ok(()),
            r = tokio::time::timeout(idle, stream.read(&mut buf[start..])) => r,
        };
        let n = match read {
            Ok(r) => r?,
            Err(_) => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::TimedOut,
                    "idle timeout",
                ));
            }
        };
        buf.truncate(start + n);
        if n == 0 {
            return Ok(());
        }
    }
}

/// How many leading octets of `buf` are whole data blocks.
pub(super) fn complete_blocks(buf: &[u8]) -> Result<usize, DecodeError> {
    let mut at = 0;
    while buf.len() - at >= 3 {
        let declared = u16::from_be_bytes([buf[at + 1], buf[at + 2]]) as usize;
        if declared < 3 {
            return Err(DecodeError::BadLength {
                declared,
                available: buf.len() - at,
            });
        }
        if at + declared > buf.len() {
            break;
        }
        at += declared;
    }
    Ok(at)
}
