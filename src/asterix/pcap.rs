//! Recorded ASTERIX as a timed sequence of datagrams: pcap (micro- and nanosecond,
//! either byte order) and pcapng captures of UDP traffic over Ethernet (with VLAN tags),
//! Linux cooked (v1, v2), raw IP or BSD loopback framing, IPv4 or IPv6; or a raw file of
//! back-to-back data blocks (no time stamps). TCP segments in a capture are not
//! reassembled: they are counted and left out.

/// One recorded datagram.
#[derive(Debug, Clone, PartialEq)]
pub struct Datagram {
    /// Capture time stamp, UNIX seconds (none in a raw file).
    pub time_s: Option<f64>,
    pub payload: Vec<u8>,
}

/// A capture's datagrams and what was left out.
#[derive(Debug, Default)]
pub struct Capture {
    pub datagrams: Vec<Datagram>,
    /// Packets that were not UDP over IP (TCP, ARP, fragments after the first, …).
    pub skipped_packets: usize,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum CaptureError {
    #[error("capture truncated at octet {0}")]
    Truncated(usize),
    #[error("unsupported link type {0}")]
    LinkType(u32),
    #[error("raw ASTERIX broken at octet {offset}: {source}")]
    Raw {
        offset: usize,
        source: super::DecodeError,
    },
}

/// Reads a pcap, pcapng or raw ASTERIX file's contents.
pub fn read(data: &[u8]) -> Result<Capture, CaptureError> {
    match data.get(..4) {
        Some([0xD4, 0xC3, 0xB2, 0xA1] | [0xA1, 0xB2, 0xC3, 0xD4])
        | Some([0x4D, 0x3C, 0xB2, 0xA1] | [0xA1, 0xB2, 0x3C, 0x4D]) => read_pcap(data),
        Some([0x0A, 0x0D, 0x0D, 0x0A]) => read_pcapng(data),
        _ => read_raw(data),
    }
}

fn read_raw(data: &[u8]) -> Result<Capture, CaptureError> {
    let mut capture = Capture::default();
    let mut offset = 0;
    while offset < data.len() {
        let len = super::block_len(&data[offset..])
            .map_err(|source| CaptureError::Raw { offset, source })?;
        capture.datagrams.push(Datagram {
            time_s: None,
            payload: data[offset..offset + len].to_vec(),
        });
        offset += len;
    }
    Ok(capture)
}

struct Cursor<'a> {
    data: &'a [u8],
    little: bool,
}

impl Cursor<'_> {
    fn u32(&self, at: usize) -> Result<u32, CaptureError> {
        let b: [u8; 4] = self
            .data
            .get(at..at + 4)
            .and_then(|s| s.try_into().ok())
            .ok_or(CaptureError::Truncated(at))?;
        Ok(if self.little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    fn u16(&self, at: usize) -> Result<u16, CaptureError> {
        let b: [u8; 2] = self
            .data
            .get(at..at + 2)
            .and_then(|s| s.try_into().ok())
            .ok_or(CaptureError::Truncated(at))?;
        Ok(if self.little {
            u16::from_le_bytes(b)
        } else {
            u16::from_be_bytes(b)
        })
    }

    fn slice(&self, at: usize, len: usize) -> Result<&[u8], CaptureError> {
        self.data
            .get(at..at.checked_add(len).ok_or(CaptureError::Truncated(at))?)
            .ok_or(CaptureError::Truncated(at))
    }
}

fn read_pcap(data: &[u8]) -> Result<Capture, CaptureError> {
    let little = data[0] == 0xD4 || data[0] == 0x4D;
    let nano = matches!(
        data[..4],
        [0x4D, 0x3C, 0xB2, 0xA1] | [0xA1, 0xB2, 0x3C, 0x4D]
    );
    let c = Cursor { data, little };
    let link = c.u32(20)?;
    let mut capture = Capture::default();
    let mut at = 24;
    while at < data.len() {
        let secs = c.u32(at)? as f64;
        let frac = c.u32(at + 4)? as f64;
        let incl = c.u32(at + 8)? as usize;
        let frame = c.slice(at + 16, incl)?;
        let time_s = secs + if nano { frac * 1e-9 } else { frac * 1e-6 };
        push_frame(&mut capture, link, frame, time_s)?;
        at += 16 + incl;
    }
    Ok(capture)
}

fn read_pcapng(data: &[u8]) -> Result<Capture, CaptureError> {
    let mut capture = Capture::default();
    // Per interface: link type and seconds per time-stamp unit.
    let mut interfaces: Vec<(u32, f64)> = Vec::new();
    let mut c = Cursor { data, little: true };
    let mut at = 0;
    while at < data.len() {
        let block_type = c.u32(at)?;
        if block_type == 0x0A0D_0D0A {
            // Section header: its byte-order magic decides the section's endianness.
            c.little = c.slice(at + 8, 4)? == [0x4D, 0x3C, 0x2B, 0x1A];
            interfaces.clear();
        }
        let len = c.u32(at + 4)? as usize;
        if len < 12 || !len.is_multiple_of(4) {
            return Err(CaptureError::Truncated(at));
        }
        let body = c.slice(at + 8, len - 12)?;
        let b = Cursor {
            data: body,
            little: c.little,
        };
        match block_type {
            1 => {
                let link = b.u16(0)? as u32;
                interfaces.push((link, if_tsresol(&b)?));
            }
            6 => {
                let iface = b.u32(0)? as usize;
                let (link, unit) = *interfaces.get(iface).ok_or(CaptureError::Truncated(at))?;
                let ts = ((b.u32(4)? as u64) << 32 | b.u32(8)? as u64) as f64 * unit;
                let incl = b.u32(12)? as usize;
                push_frame(&mut capture, link, b.slice(20, incl)?, ts)?;
            }
            _ => {}
        }
        at += len;
    }
    Ok(capture)
}

/// The interface's time-stamp resolution option (default microseconds).
fn if_tsresol(b: &Cursor) -> Result<f64, CaptureError> {
    let mut at = 8;
    while at + 4 <= b.data.len() {
        let (code, len) = (b.u16(at)?, b.u16(at + 2)? as usize);
        if code == 0 {
            break;
        }
        if code == 9 && len >= 1 {
            let r = b.slice(at + 4, 1)?[0];
            let exp = (r & 0x7F) as i32;
            return Ok(if r & 0x80 == 0 {
                10f64.powi(-exp)
            } else {
                2f64.powi(-exp)
            });
        }
        at += 4 + len.div_ceil(4) * 4;
    }
    Ok(1e-6)
}

fn push_frame(
    capture: &mut Capture,
    link: u32,
    frame: &[u8],
    time_s: f64,
) -> Result<(), CaptureError> {
    let ip = match link {
        1 => ethernet_payload(frame),
        // Linux cooked capture v1 and v2 headers, BSD loopback's address family.
        113 => frame.get(16..),
        276 => frame.get(20..),
        0 => frame.get(4..),
        12 | 101 => Some(frame),
        other => return Err(CaptureError::LinkType(other)),
    };
    match ip.and_then(udp_payload) {
        Some(payload) => capture.datagrams.push(Datagram {
            time_s: Some(time_s),
            payload: payload.to_vec(),
        }),
        None => capture.skipped_packets += 1,
    }
    Ok(())
}

fn ethernet_payload(frame: &[u8]) -> Option<&[u8]> {
    let mut at = 12;
    loop {
        let ethertype = u16::from_be_bytes([*frame.get(at)?, *frame.get(at + 1)?]);
        if ethertype == 0x8100 || ethertype == 0x88A8 {
            at += 4;
            continue;
        }
        return frame.get(at + 2..);
    }
}

/// The UDP payload of an IPv4 or IPv6 packet (version from the first nibble).
fn udp_payload(ip: &[u8]) -> Option<&[u8]> {
    let (proto, udp) = match ip.first()? >> 4 {
        4 => {
            let ihl = (ip[0] & 0x0F) as usize * 4;
            let total = u16::from_be_bytes([*ip.get(2)?, *ip.get(3)?]) as usize;
            let frag = u16::from_be_bytes([*ip.get(6)?, *ip.get(7)?]);
            // Later fragments, or a first fragment with more to come, are not whole.
            if frag & 0x3FFF != 0 {
                return None;
            }
            (*ip.get(9)?, ip.get(ihl.max(20)..total.min(ip.len()))?)
        }
        6 => (*ip.get(6)?, ip.get(40..)?),
        _ => return None,
    };
    if proto != 17 {
        return None;
    }
    let len = u16::from_be_bytes([*udp.get(4)?, *udp.get(5)?]) as usize;
    udp.get(8..len.min(udp.len()).max(8))
}

#[cfg(test)]
mod tests {
    use super::*;

    const PCAP: &[u8] = include_bytes!("../../tests/data/asterix/cat_034_048.pcap");

    #[test]
    fn reads_the_real_capture() {
        let c = read(PCAP).unwrap();
        assert!(!c.datagrams.is_empty());
        assert_eq!(c.skipped_packets, 0);
        for d in &c.datagrams {
            assert!(matches!(d.payload[0], 34 | 48), "{}", d.payload[0]);
            let t = d.time_s.unwrap();
            assert!((1.4e9..2.0e9).contains(&t), "{t}");
        }
    }

    #[test]
    fn pcapng_gives_the_same_datagrams() {
        let pcap = read(PCAP).unwrap();
        // Rewrite the capture as pcapng: SHB, one IDB (Ethernet, µs), EPBs.
        let mut ng = Vec::new();
        let block = |ng: &mut Vec<u8>, t: u32, body: &[u8]| {
            let len = (12 + body.len().div_ceil(4) * 4) as u32;
            ng.extend_from_slice(&t.to_le_bytes());
            ng.extend_from_slice(&len.to_le_bytes());
            ng.extend_from_slice(body);
            ng.resize(ng.len() + (4 - body.len() % 4) % 4, 0);
            ng.extend_from_slice(&len.to_le_bytes());
        };
        let mut shb = vec![0x4D, 0x3C, 0x2B, 0x1A, 1, 0, 0, 0];
        shb.extend_from_slice(&u64::MAX.to_le_bytes());
        block(&mut ng, 0x0A0D_0D0A, &shb);
        block(&mut ng, 1, &[1, 0, 0, 0, 0, 0, 4, 0]);
        let mut at = 24;
        while at < PCAP.len() {
            let incl = u32::from_le_bytes(PCAP[at + 8..at + 12].try_into().unwrap()) as usize;
            let us = u32::from_le_bytes(PCAP[at..at + 4].try_into().unwrap()) as u64 * 1_000_000
                + u32::from_le_bytes(PCAP[at + 4..at + 8].try_into().unwrap()) as u64;
            let mut epb = vec![0u8; 4];
            epb.extend_from_slice(&((us >> 32) as u32).to_le_bytes());
            epb.extend_from_slice(&(us as u32).to_le_bytes());
            epb.extend_from_slice(&(incl as u32).to_le_bytes());
            epb.extend_from_slice(&(incl as u32).to_le_bytes());
            epb.extend_from_slice(&PCAP[at + 16..at + 16 + incl]);
            block(&mut ng, 6, &epb);
            at += 16 + incl;
        }
        let c = read(&ng).unwrap();
        assert_eq!(c.datagrams.len(), pcap.datagrams.len());
        for (a, b) in c.datagrams.iter().zip(&pcap.datagrams) {
            assert_eq!(a.payload, b.payload);
            assert!((a.time_s.unwrap() - b.time_s.unwrap()).abs() < 1e-6);
        }
    }

    #[test]
    fn a_short_ip_header_is_skipped_not_a_panic() {
        // Found by the fuzzer: an IPv4 frame of 9 octets.
        let mut pcap = PCAP[..24].to_vec();
        let frame = [
            &[0u8; 12][..],
            &[0x08, 0x00],
            &[0x45, 0, 0, 9, 0, 0, 0, 0, 0],
        ]
        .concat();
        pcap.extend_from_slice(&[0; 8]);
        pcap.extend_from_slice(&(frame.len() as u32).to_le_bytes());
        pcap.extend_from_slice(&(frame.len() as u32).to_le_bytes());
        pcap.extend_from_slice(&frame);
        let c = read(&pcap).unwrap();
        assert_eq!((c.datagrams.len(), c.skipped_packets), (0, 1));
    }

    #[test]
    fn raw_files_split_into_blocks_and_truncation_is_an_error() {
        let raw = include_bytes!("../../tests/data/asterix/cat048.raw");
        let mut two = raw.to_vec();
        two.extend_from_slice(raw);
        assert_eq!(read(&two).unwrap().datagrams.len(), 2);
        assert!(read(&two[..two.len() - 1]).is_err());
        assert!(read(&PCAP[..PCAP.len() - 3]).is_err());
    }
}
