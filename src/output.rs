//! ASTERIX output sockets: one UDP sender to the configured CAT048, CAT062 and CAT063
//! destinations (unicast or multicast addresses). Sending never waits: a datagram the socket cannot take at once is
//! counted as dropped.

use std::net::SocketAddr;
use std::sync::Arc;

use tokio::net::UdpSocket;

use crate::config::Config;
use crate::infra::telemetry::Telemetry;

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

pub struct Publisher {
    socket: UdpSocket,
    cat048: Vec<SocketAddr>,
    cat062: Vec<SocketAddr>,
    cat063: Vec<SocketAddr>,
    telemetry: Arc<Telemetry>,
}

impl Publisher {
    /// A sender for the configured destinations; `None` when there are none.
    pub(crate) async fn bind(
        config: &Config,
        telemetry: Arc<Telemetry>,
    ) -> std::io::Result<Option<Publisher>> {
        let a = &config.asterix;
        if a.cat048_destinations.is_empty()
            && a.cat062_destinations.is_empty()
            && a.cat063_destinations.is_empty()
        {
            return Ok(None);
        }
        let any_v6 = a
            .cat048_destinations
            .iter()
            .chain(&a.cat062_destinations)
            .chain(&a.cat063_destinations)
            .any(SocketAddr::is_ipv6);
        let socket = UdpSocket::bind(if any_v6 { "[::]:0" } else { "0.0.0.0:0" }).await?;
        Ok(Some(Publisher {
            socket,
            cat048: a.cat048_destinations.clone(),
            cat062: a.cat062_destinations.clone(),
            cat063: a.cat063_destinations.clone(),
            telemetry,
        }))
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
        for to in &self.cat048 {
            self.send(datagram, *to);
        }
    }

    /// Sends CAT062 datagrams holding `records` track records in all.
    pub(crate) fn send_cat062(&self, datagrams: &[Vec<u8>], records: usize) {
        self.telemetry
            .asterix("cat062_records_sent")
            .inc_by(records as u64);
        for d in datagrams {
            for to in &self.cat062 {
                self.send(d, *to);
            }
        }
    }

    /// Sends CAT063 datagrams holding `records` sensor status records in all.
    pub(crate) fn send_cat063(&self, datagrams: &[Vec<u8>], records: usize) {
        self.telemetry
            .asterix("cat063_records_sent")
            .inc_by(records as u64);
        for d in datagrams {
            for to in &self.cat063 {
                self.send(d, *to);
            }
        }
    }

    fn send(&self, datagram: &[u8], to: SocketAddr) {
        if self.socket.try_send_to(datagram, to).is_err() {
            self.telemetry.asterix("output_dropped_datagrams").inc();
        }
    }
}
