//! ASTERIX output: one UDP sender to the configured CAT048, CAT062 and CAT063
//! destinations (unicast or multicast addresses), and a connection to each TCP one
//! ([`tcp`]). Sending never waits: a block a socket or a connection cannot take at once
//! is counted as dropped.

mod tcp;

use std::net::SocketAddr;
use std::sync::Arc;

use tokio::net::UdpSocket;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use crate::config::{Config, Destination};
use crate::infra::telemetry::Telemetry;
use tcp::TcpOut;

/// Records are packed into datagrams of at most this size (one Ethernet frame).
pub(crate) const MAX_DATAGRAM: usize = 1400;

/// `items` encoded as records of `category`, packed into blocks of one datagram each,
/// at most [`MAX_DATAGRAM`] octets (a record larger than that goes alone).
pub(crate) fn datagrams<T>(
    category: u8,
    items: &[T],
    encode: impl Fn(&T, &mut Vec<u8>),
) -> Vec<Vec<u8>> {
    let mut datagrams = Vec::new();
    let mut records = Vec::new();
    let mut one = Vec::new();
    let mut close = |records: &mut Vec<u8>| {
        let mut d = Vec::new();
        crate::asterix::write_block(category, records, &mut d);
        datagrams.push(d);
        records.clear();
    };
    for item in items {
        one.clear();
        encode(item, &mut one);
        if !records.is_empty() && records.len() + one.len() + 3 > MAX_DATAGRAM {
            close(&mut records);
        }
        records.extend_from_slice(&one);
    }
    if !records.is_empty() {
        close(&mut records);
    }
    datagrams
}

/// The destinations of one output kind.
#[derive(Default)]
struct Destinations {
    udp: Vec<SocketAddr>,
    tcp: Vec<TcpOut>,
}

impl Destinations {
    fn is_empty(&self) -> bool {
        self.udp.is_empty() && self.tcp.is_empty()
    }
}

pub struct Publisher {
    socket: UdpSocket,
    cat048: Destinations,
    cat062: Destinations,
    cat063: Destinations,
    telemetry: Arc<Telemetry>,
}

impl Publisher {
    /// A sender for the configured destinations, and the tasks of its TCP ones (which
    /// end on `shutdown`); `None` when there are none.
    pub(crate) async fn bind(
        config: &Config,
        telemetry: Arc<Telemetry>,
        shutdown: &CancellationToken,
    ) -> std::io::Result<Option<(Publisher, Vec<JoinHandle<()>>)>> {
        let a = &config.asterix;
        let all = || {
            a.cat048_destinations
                .iter()
                .chain(&a.cat062_destinations)
                .chain(&a.cat063_destinations)
        };
        if all().next().is_none() {
            return Ok(None);
        }
        let any_v6 = all().any(|d| matches!(d, Destination::Udp(to) if to.is_ipv6()));
        let socket = UdpSocket::bind(if any_v6 { "[::]:0" } else { "0.0.0.0:0" }).await?;
        let mut tasks = Vec::new();
        let mut split = |list: &[Destination]| {
            let mut d = Destinations::default();
            for &to in list {
                match to {
                    Destination::Udp(to) => d.udp.push(to),
                    Destination::Tcp(to) => {
                        let (out, task) = TcpOut::spawn(to, telemetry.clone(), shutdown.clone());
                        d.tcp.push(out);
                        tasks.push(task);
                    }
                }
            }
            d
        };
        let (cat048, cat062, cat063) = (
            split(&a.cat048_destinations),
            split(&a.cat062_destinations),
            split(&a.cat063_destinations),
        );
        let publisher = Publisher {
            socket,
            cat048,
            cat062,
            cat063,
            telemetry,
        };
        Ok(Some((publisher, tasks)))
    }

    pub(crate) fn forwards_cat048(&self) -> bool {
        !self.cat048.is_empty()
    }

    pub(crate) fn sends_cat062(&self) -> bool {
        !self.cat062.is_empty()
    }

    pub(crate) fn sends_cat063(&self) -> bool {
        !self.cat063.is_empty()
    }

    pub(crate) fn send_cat048(&self, datagram: &[u8]) {
        self.telemetry
            .asterix("cat048_forwarded_octets")
            .inc_by(datagram.len() as u64);
        self.send(datagram, &self.cat048);
    }

    /// Sends CAT062 datagrams holding `records` track records in all.
    pub(crate) fn send_cat062(&self, datagrams: &[Vec<u8>], records: usize) {
        self.telemetry
            .asterix("cat062_records_sent")
            .inc_by(records as u64);
        for d in datagrams {
            self.send(d, &self.cat062);
        }
    }

    /// Sends CAT063 datagrams holding `records` sensor status records in all.
    pub(crate) fn send_cat063(&self, datagrams: &[Vec<u8>], records: usize) {
        self.telemetry
            .asterix("cat063_records_sent")
            .inc_by(records as u64);
        for d in datagrams {
            self.send(d, &self.cat063);
        }
    }

    /// One block to every destination of a kind.
    fn send(&self, block: &[u8], to: &Destinations) {
        for &addr in &to.udp {
            if self.socket.try_send_to(block, addr).is_err() {
                self.telemetry.asterix("output_dropped_datagrams").inc();
            }
        }
        if !to.tcp.is_empty() {
            let shared: Arc<[u8]> = block.into();
            for out in &to.tcp {
                out.send(shared.clone());
            }
        }
    }
}
