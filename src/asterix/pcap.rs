//! Recorded ASTERIX as a timed sequence of datagrams: pcap (micro- and nanosecond,
//! either byte order) and pcapng captures of UDP traffic over Ethernet (with VLAN tags),
//! Linux cooked (v1, v2), raw IP or BSD loopback framing, IPv4 or IPv6; or a raw file of
//! back-to-back data blocks (no time stamps). TCP segments in a capture are not
//! reassembled: they are counted and left out. The capture formats are read by
//! `pcap-parser`, the link, IP and UDP layers by `etherparse`.

use etherparse::{SlicedPacket, TransportSlice};
use pcap_parser::data::PacketData;
use pcap_parser::{Block, Linktype, PcapBlockOwned};

/// One recorded datagram.
#[derive(Debug, Clone, PartialEq)]
pub struct Datagram {
    /// Capture time stamp, UNIX seconds (none in a raw file).
    pub(crate) time_s: Option<f64>,
    pub payload: Vec<u8>,
}

/// A capture's datagrams and what was left out.
#[derive(Debug, Default)]
pub struct Capture {
    pub datagrams: Vec<Datagram>,
    /// Packets that were not UDP over IP (TCP, ARP, fragments after the first, …).
    pub(crate) skipped_packets: usize,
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

/// The octet offset of what is left of `data`.
fn offset(data: &[u8], rest: &[u8]) -> usize {
    data.len() - rest.len()
}

fn read_pcap(data: &[u8]) -> Result<Capture, CaptureError> {
    let (mut rest, header) =
        pcap_parser::parse_pcap_header(data).map_err(|_| CaptureError::Truncated(0))?;
    let frame = if header.is_bigendian() {
        pcap_parser::parse_pcap_frame_be
    } else {
        pcap_parser::parse_pcap_frame
    };
    let unit = if header.is_nanosecond_precision() {
        1e-9
    } else {
        1e-6
    };
    let mut capture = Capture::default();
    while !rest.is_empty() {
        let (next, block) = frame(rest).map_err(|_| CaptureError::Truncated(offset(data, rest)))?;
        let time_s = block.ts_sec as f64 + block.ts_usec as f64 * unit;
        push_frame(&mut capture, header.network, block.data, time_s)?;
        rest = next;
    }
    Ok(capture)
}

fn read_pcapng(data: &[u8]) -> Result<Capture, CaptureError> {
    let blocks =
        pcap_parser::PcapNGSlice::from_slice(data).map_err(|_| CaptureError::Truncated(0))?;
    let mut capture = Capture::default();
    // Per interface of the current section: link type, units per second, offset.
    let mut interfaces: Vec<(Linktype, u64, u64)> = Vec::new();
    for (i, block) in blocks.enumerate() {
        let block = block.map_err(|_| CaptureError::Truncated(i))?;
        match block {
            PcapBlockOwned::NG(Block::SectionHeader(_)) => interfaces.clear(),
            PcapBlockOwned::NG(Block::InterfaceDescription(idb)) => {
                let resolution = idb.ts_resolution().ok_or(CaptureError::Truncated(i))?;
                interfaces.push((idb.linktype, resolution, idb.ts_offset() as u64));
            }
            PcapBlockOwned::NG(Block::EnhancedPacket(epb)) => {
                let (link, resolution, ts_offset) = *interfaces
                    .get(epb.if_id as usize)
                    .ok_or(CaptureError::Truncated(i))?;
                let time_s = epb.decode_ts_f64(ts_offset, resolution);
                let frame = &epb.data[..(epb.caplen as usize).min(epb.data.len())];
                push_frame(&mut capture, link, frame, time_s)?;
            }
            _ => {}
        }
    }
    Ok(capture)
}

/// Keeps the UDP payload of a captured frame; anything else is counted as skipped.
fn push_frame(
    capture: &mut Capture,
    link: Linktype,
    frame: &[u8],
    time_s: f64,
) -> Result<(), CaptureError> {
    // DLT_RAW is 12 on some systems, 101 (LINKTYPE_RAW) in files.
    let packet = if link.0 == 12 {
        pcap_parser::data::get_packetdata_raw(frame, frame.len())
    } else {
        pcap_parser::data::get_packetdata(frame, link, frame.len())
    };
    let sliced = match packet {
        Some(PacketData::L2(ethernet)) => SlicedPacket::from_ethernet(ethernet).ok(),
        Some(PacketData::L3(_, ip)) => SlicedPacket::from_ip(ip).ok(),
        Some(PacketData::L4(..)) | None => None,
        Some(PacketData::Unsupported(_)) => return Err(CaptureError::LinkType(link.0 as u32)),
    };
    match sliced.and_then(|p| p.transport) {
        Some(TransportSlice::Udp(udp)) => capture.datagrams.push(Datagram {
            time_s: Some(time_s),
            payload: udp.payload().to_vec(),
        }),
        _ => capture.skipped_packets += 1,
    }
    Ok(())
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
