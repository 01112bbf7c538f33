//! ASTERIX: EUROCONTROL's surveillance data exchange format, decoded and encoded here
//! without a third-party codec.
//!
//! - this module: data-block framing, the FSPEC, item sizing from a category's UAP
//!   (every item is sized, so present-but-unused items, RE and SP are skipped exactly),
//!   time-of-day resolution and the unit conversions shared by the categories;
//! - [`cat048`]: monoradar target reports in (and re-emitted corrected, and encoded by
//!   the simulator);
//! - [`cat034`]: monoradar service messages (north marker, sector, rotation period,
//!   site, collimation error);
//! - [`cat021`]: ADS-B target reports, the GPS references;
//! - [`cat062`]: system tracks out;
//! - [`pcap`]: pcap / pcapng captures and raw files as a timed sequence of datagrams.
//!
//! A decoding failure never panics: it is a [`DecodeError`] naming what was wrong.
//! A broken record makes the rest of its block unreadable (records carry no length),
//! but the next block of the datagram is still used when the block framing holds.

pub mod cat021;
pub mod cat034;
pub mod cat048;
pub mod cat062;
pub mod cat063;
pub mod pcap;

/// One nautical mile in metres.
pub(crate) const NM_M: f64 = 1852.0;
/// One foot in metres.
pub(crate) const FT_M: f64 = 0.3048;
const DAY_S: f64 = 86_400.0;

/// Why a block or record could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("block shorter than its 3-octet header")]
    ShortHeader,
    #[error("block length {declared} is invalid ({available} octets available)")]
    BadLength { declared: usize, available: usize },
    #[error("record truncated in {item}")]
    Truncated { item: &'static str },
    #[error("FSPEC names FRN {frn}, which the UAP does not define")]
    UndefinedItem { frn: usize },
    #[error("{item} names subfield {index}, which it does not define")]
    UndefinedSubfield { item: &'static str, index: usize },
    #[error("explicit item {item} has length {len}")]
    BadExplicit { item: &'static str, len: usize },
    #[error("record has no mandatory item {item}")]
    Missing { item: &'static str },
}

impl DecodeError {
    /// A short label for counting.
    pub(crate) fn reason(&self) -> &'static str {
        match self {
            DecodeError::ShortHeader => "asterix_short_header",
            DecodeError::BadLength { .. } => "asterix_block_length",
            DecodeError::Truncated { .. } => "asterix_truncated",
            DecodeError::UndefinedItem { .. } | DecodeError::UndefinedSubfield { .. } => {
                "asterix_undefined_item"
            }
            DecodeError::BadExplicit { .. } => "asterix_explicit_length",
            DecodeError::Missing { .. } => "asterix_missing_item",
        }
    }
}

/// One data block: category and the records' octets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Block<'a> {
    pub category: u8,
    pub records: &'a [u8],
}

/// The data blocks of a datagram or a stream buffer, in order. After a framing error
/// the iterator ends: the next block's start is unknown.
pub fn blocks(data: &[u8]) -> Blocks<'_> {
    Blocks { rest: data }
}

pub struct Blocks<'a> {
    rest: &'a [u8],
}

impl<'a> Iterator for Blocks<'a> {
    type Item = Result<Block<'a>, DecodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.rest.is_empty() {
            return None;
        }
        let data = std::mem::take(&mut self.rest);
        match block_len(data) {
            Ok(len) => {
                self.rest = &data[len..];
                Some(Ok(Block {
                    category: data[0],
                    records: &data[3..len],
                }))
            }
            Err(e) => Some(Err(e)),
        }
    }
}

/// The length of the block starting at `data[0]`, checked against what is there.
pub(crate) fn block_len(data: &[u8]) -> Result<usize, DecodeError> {
    if data.len() < 3 {
        return Err(DecodeError::ShortHeader);
    }
    let declared = u16::from_be_bytes([data[1], data[2]]) as usize;
    if declared < 3 || declared > data.len() {
        return Err(DecodeError::BadLength {
            declared,
            available: data.len(),
        });
    }
    Ok(declared)
}

/// A decoded record of a category gridlock reads.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    TargetReport(cat048::TargetReport),
    Service(cat034::ServiceMessage),
    Adsb(cat021::AdsbReport),
    SensorStatus(cat063::SensorStatus),
}

impl Message {
    pub fn to_json(&self) -> serde_json::Value {
        match self {
            Message::TargetReport(r) => r.to_json(),
            Message::Service(m) => m.to_json(),
            Message::Adsb(r) => r.to_json(),
            Message::SensorStatus(s) => s.to_json(),
        }
    }
}

/// What one step through a datagram found.
#[derive(Debug)]
// Handed by value to a callback and never stored: boxing would allocate per record.
#[allow(clippy::large_enum_variant)]
pub enum Event<'a> {
    /// A record, with the index of its block in the datagram.
    Record {
        block: usize,
        record: Record<'a>,
        message: Message,
    },
    /// A whole block of a category gridlock does not read, skipped by its length.
    OtherCategory(u8),
    /// A broken block or record; what followed it in the same block is lost.
    Error(DecodeError),
}

/// Walks every record of every block of `data`, in order.
pub fn decode(data: &[u8], mut on: impl FnMut(Event<'_>)) {
    for (index, block) in blocks(data).enumerate() {
        let block = match block {
            Ok(b) => b,
            Err(e) => return on(Event::Error(e)),
        };
        let uap = match block.category {
            cat048::CATEGORY => cat048::UAP,
            cat034::CATEGORY => cat034::UAP,
            cat021::CATEGORY => cat021::UAP,
            cat063::CATEGORY => cat063::UAP,
            other => {
                on(Event::OtherCategory(other));
                continue;
            }
        };
        for record in records(uap, block.records) {
            // A record that cannot be sized ends the block; one that lacks a mandatory
            // item is refused alone, its length being known.
            let record = match record {
                Ok(r) => r,
                Err(e) => {
                    on(Event::Error(e));
                    break;
                }
            };
            let message = match block.category {
                cat048::CATEGORY => cat048::decode(&record).map(Message::TargetReport),
                cat034::CATEGORY => cat034::decode(&record).map(Message::Service),
                cat063::CATEGORY => cat063::decode(&record).map(Message::SensorStatus),
                _ => cat021::decode(&record).map(Message::Adsb),
            };
            match message {
                Ok(message) => on(Event::Record {
                    block: index,
                    record,
                    message,
                }),
                Err(e) => on(Event::Error(e)),
            }
        }
    }
}

/// How an item's length is found, as the category specifications define it.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Format {
    Fixed(usize),
    /// Extents of this many octets, chained by the low bit of each extent's last octet.
    Extended(usize),
    /// A one-octet repetition count, then that many elements of this size.
    Repetitive(usize),
    /// A one-octet length that counts itself (RE, SP).
    Explicit,
    /// An FX-chained primary subfield naming which of these subfields follow.
    Compound(&'static [Format]),
    /// A spare position of a compound item's primary subfield.
    Spare,
}

/// A category's user application profile: the item at each FRN (index FRN − 1),
/// `None` for spare FRNs.
pub(crate) type Uap = &'static [Option<(&'static str, Format)>];

/// The largest FRN any supported UAP uses.
const MAX_FRN: usize = 56;

/// Where each item of one record lies in the block's octets.
#[derive(Debug, Clone)]
pub struct Record<'a> {
    data: &'a [u8],
    /// (start, end) per FRN − 1; start == end when absent.
    spans: [(u16, u16); MAX_FRN],
    pub(crate) len: usize,
}

impl<'a> Record<'a> {
    /// Sizes every item of the record starting at `data[0]` (within a block, so it is at
    /// most 65 532 octets).
    pub(crate) fn parse(uap: Uap, data: &'a [u8]) -> Result<Record<'a>, DecodeError> {
        let data = &data[..data.len().min(u16::MAX as usize)];
        let mut spans = [(0u16, 0u16); MAX_FRN];
        let mut pos = 0;
        let mut present = [false; MAX_FRN];
        let mut frn_base = 0;
        loop {
            let octet = *data
                .get(pos)
                .ok_or(DecodeError::Truncated { item: "FSPEC" })?;
            pos += 1;
            for bit in 0..7 {
                if octet & (0x80 >> bit) != 0 {
                    let frn = frn_base + bit;
                    if frn >= uap.len() || uap[frn].is_none() {
                        return Err(DecodeError::UndefinedItem { frn: frn + 1 });
                    }
                    present[frn] = true;
                }
            }
            frn_base += 7;
            if octet & 1 == 0 {
                break;
            }
            if frn_base >= uap.len() {
                return Err(DecodeError::UndefinedItem { frn: frn_base + 1 });
            }
        }
        for (frn, slot) in uap.iter().enumerate().take(frn_base.min(uap.len())) {
            if !present[frn] {
                continue;
            }
            let Some((name, format)) = slot else {
                continue;
            };
            let len = item_len(*format, &data[pos..], name)?;
            spans[frn] = (pos as u16, (pos + len) as u16);
            pos += len;
        }
        Ok(Record {
            data,
            spans,
            len: pos,
        })
    }

    /// The octets of the item at `frn` (1-based), when present.
    pub(crate) fn item(&self, frn: usize) -> Option<&'a [u8]> {
        let (s, e) = *self.spans.get(frn.checked_sub(1)?)?;
        (e > s).then(|| &self.data[s as usize..e as usize])
    }

    /// The byte range of the item at `frn` within the record.
    pub(crate) fn span(&self, frn: usize) -> Option<std::ops::Range<usize>> {
        let (s, e) = *self.spans.get(frn.checked_sub(1)?)?;
        (e > s).then_some(s as usize..e as usize)
    }

    /// The record's own octets.
    pub(crate) fn bytes(&self) -> &'a [u8] {
        &self.data[..self.len]
    }
}

/// The records of one block, sized with `uap`. After a broken record the iterator ends.
pub(crate) fn records<'a>(
    uap: Uap,
    block: &'a [u8],
) -> impl Iterator<Item = Result<Record<'a>, DecodeError>> {
    let mut rest = block;
    std::iter::from_fn(move || {
        if rest.is_empty() {
            return None;
        }
        match Record::parse(uap, rest) {
            Ok(r) => {
                rest = &rest[r.len..];
                Some(Ok(r))
            }
            Err(e) => {
                rest = &[];
                Some(Err(e))
            }
        }
    })
}

fn item_len(format: Format, data: &[u8], item: &'static str) -> Result<usize, DecodeError> {
    let need = |n: usize| {
        if n <= data.len() {
            Ok(n)
        } else {
            Err(DecodeError::Truncated { item })
        }
    };
    match format {
        Format::Fixed(n) => need(n),
        Format::Extended(n) => {
            let mut len = 0;
            loop {
                len = need(len + n)?;
                if data[len - 1] & 1 == 0 {
                    return Ok(len);
                }
            }
        }
        Format::Repetitive(n) => {
            let rep = *data.first().ok_or(DecodeError::Truncated { item })? as usize;
            need(1 + rep * n)
        }
        Format::Explicit => {
            let len = *data.first().ok_or(DecodeError::Truncated { item })? as usize;
            if len == 0 {
                return Err(DecodeError::BadExplicit { item, len });
            }
            need(len)
        }
        Format::Compound(subfields) => {
            let primary = item_len(Format::Extended(1), data, item)?;
            let mut pos = primary;
            for (i, octet) in data[..primary].iter().enumerate() {
                for bit in 0..7 {
                    if octet & (0x80 >> bit) == 0 {
                        continue;
                    }
                    let undefined = DecodeError::UndefinedSubfield {
                        item,
                        index: i * 7 + bit + 1,
                    };
                    match subfields.get(i * 7 + bit) {
                        None | Some(Format::Spare) => return Err(undefined),
                        Some(sub) => pos += item_len(*sub, &data[pos..], item)?,
                    }
                }
            }
            Ok(pos)
        }
        Format::Spare => Err(DecodeError::UndefinedSubfield { item, index: 0 }),
    }
}

/// Writes an FSPEC naming the 1-based `frns` (ascending).
pub(crate) fn write_fspec(out: &mut Vec<u8>, frns: &[usize]) {
    let last = frns.iter().copied().max().unwrap_or(1);
    let octets = last.div_ceil(7);
    let start = out.len();
    out.resize(start + octets, 0);
    for &frn in frns {
        let i = (frn - 1) / 7;
        out[start + i] |= 0x80 >> ((frn - 1) % 7);
    }
    for i in 0..octets - 1 {
        out[start + i] |= 1;
    }
}

/// Wraps records into one data block.
pub(crate) fn write_block(category: u8, records: &[u8], out: &mut Vec<u8>) {
    let len = records.len() + 3;
    out.push(category);
    out.extend_from_slice(&(len as u16).to_be_bytes());
    out.extend_from_slice(records);
}

/// A big-endian unsigned integer of up to 8 octets.
pub(crate) fn be_uint(b: &[u8]) -> u64 {
    b.iter().fold(0, |acc, &x| (acc << 8) | x as u64)
}

/// A big-endian two's complement integer of `bits` bits in up to 8 octets.
pub(crate) fn be_int(b: &[u8], bits: u32) -> i64 {
    let v = be_uint(b) & ((1u64 << bits) - 1);
    let shift = 64 - bits;
    ((v << shift) as i64) >> shift
}

/// Appends the low `octets` octets of `v`, big-endian.
pub(crate) fn put_int(out: &mut Vec<u8>, v: i64, octets: usize) {
    out.extend_from_slice(&v.to_be_bytes()[8 - octets..]);
}

/// Time of day (seconds since UTC midnight) as absolute UNIX seconds: the instant with
/// that time of day nearest `reference_s` (the receive clock, or a capture's time
/// stamp). A report stamped 23:59:59 and received at 00:00:01 lands on the day before;
/// one stamped 00:00:01 and received at 23:59:59, on the day after.
pub(crate) fn resolve_time_of_day(tod_s: f64, reference_s: f64) -> f64 {
    let midnight = (reference_s / DAY_S).floor() * DAY_S;
    let t = midnight + tod_s;
    let d = t - reference_s;
    if d > DAY_S / 2.0 {
        t - DAY_S
    } else if d < -DAY_S / 2.0 {
        t + DAY_S
    } else {
        t
    }
}

/// The latest UNIX time with time of day `tod_s` not after `latest_s`.
pub(crate) fn resolve_time_of_day_before(tod_s: f64, latest_s: f64) -> f64 {
    let t = (latest_s / DAY_S).floor() * DAY_S + tod_s;
    if t > latest_s { t - DAY_S } else { t }
}

/// Seconds since UTC midnight of a UNIX time.
pub(crate) fn time_of_day(t_s: f64) -> f64 {
    t_s.rem_euclid(DAY_S)
}

/// Pressure altitude of a flight level in the standard atmosphere: FL × 100 ft. It is
/// not a geometric height (no QNH, no geoid); at the ranges of an en-route radar the
/// difference moves the plot's ground position by metres at most.
pub(crate) fn flight_level_to_m(fl: f64) -> f64 {
    fl * 100.0 * FT_M
}

pub(crate) fn m_to_flight_level(m: f64) -> f64 {
    m / (100.0 * FT_M)
}

/// The Mode S address as it is written in plots and references: six upper-case hex
/// digits.
pub(crate) fn address_id(address: u32) -> String {
    format!("{address:06X}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_of_day_resolves_across_midnight() {
        let day = 1_700_006_400.0; // a UTC midnight
        assert_eq!(day % DAY_S, 0.0);
        assert_eq!(resolve_time_of_day(10.0, day + 12.0), day + 10.0);
        assert_eq!(resolve_time_of_day(86_399.0, day + 1.0), day - 1.0);
        assert_eq!(resolve_time_of_day(1.0, day - 1.0), day + 1.0);
        assert_eq!(resolve_time_of_day(43_000.0, day + 100.0), day + 43_000.0);
        // Never after the latest instant allowed: a day earlier instead.
        assert_eq!(resolve_time_of_day_before(10.0, day + 12.0), day + 10.0);
        assert_eq!(
            resolve_time_of_day_before(1.0, day - 1.0),
            day + 1.0 - DAY_S
        );
        assert_eq!(
            resolve_time_of_day_before(43_000.0, day + 100.0),
            day + 43_000.0 - DAY_S
        );
    }

    #[test]
    fn fspec_round_trips() {
        let mut out = Vec::new();
        write_fspec(&mut out, &[1, 2, 8, 15]);
        assert_eq!(out, vec![0xC1, 0x81, 0x80]);
        let mut out = Vec::new();
        write_fspec(&mut out, &[1, 7]);
        assert_eq!(out, vec![0x82]);
    }

    #[test]
    fn signed_fields() {
        assert_eq!(be_int(&[0xFF, 0xFF], 16), -1);
        assert_eq!(be_int(&[0x3F, 0xFF], 14), -1);
        assert_eq!(be_int(&[0x1F, 0xFF], 14), 8191);
        let mut v = Vec::new();
        put_int(&mut v, -2, 3);
        assert_eq!(v, vec![0xFF, 0xFF, 0xFE]);
    }

    #[test]
    fn framing_errors_are_values() {
        assert_eq!(blocks(&[48, 0]).next(), Some(Err(DecodeError::ShortHeader)));
        assert!(matches!(
            blocks(&[48, 0, 9, 1]).next(),
            Some(Err(DecodeError::BadLength { declared: 9, .. }))
        ));
        let two = [34u8, 0, 4, 0xAA, 48, 0, 3];
        let got: Vec<_> = blocks(&two).map(|b| b.unwrap().category).collect();
        assert_eq!(got, vec![34, 48]);
    }

    mod properties {
        use super::super::*;
        use proptest::prelude::*;

        const PCAP: &[u8] = include_bytes!("../../tests/data/asterix/cat_034_048.pcap");
        const CAT048: &[u8] = include_bytes!("../../tests/data/asterix/cat048.raw");

        fn count_records(data: &[u8]) -> (usize, usize) {
            let (mut records, mut errors) = (0, 0);
            decode(data, |e| match e {
                Event::Record { .. } => records += 1,
                Event::Error(_) => errors += 1,
                Event::OtherCategory(_) => {}
            });
            (records, errors)
        }

        fn real_datagrams() -> Vec<Vec<u8>> {
            pcap::read(PCAP)
                .unwrap()
                .datagrams
                .into_iter()
                .map(|d| d.payload)
                .collect()
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(2000))]

            #[test]
            fn random_bytes_never_panic(data in proptest::collection::vec(any::<u8>(), 0..600)) {
                count_records(&data);
                let _ = pcap::read(&data);
            }

            #[test]
            fn random_records_in_valid_blocks_never_panic(
                cat in prop::sample::select(vec![21u8, 34, 48, 62]),
                body in proptest::collection::vec(any::<u8>(), 0..300),
            ) {
                let mut data = Vec::new();
                write_block(cat, &body, &mut data);
                count_records(&data);
            }

            #[test]
            fn mutated_real_traffic_never_panics_and_later_blocks_survive(
                index in 0usize..200,
                flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
                cut in any::<usize>(),
            ) {
                let datagrams = real_datagrams();
                let mut d = datagrams[index % datagrams.len()].clone();
                for (at, v) in &flips {
                    let i = at % d.len();
                    d[i] ^= v | 1;
                }
                d.truncate(1 + cut % d.len());
                count_records(&d);
                // A corrupted block whose length octets survived does not take the next
                // block down with it.
                if let Ok(len) = block_len(&d) {
                    let mut two = d[..len].to_vec();
                    two.extend_from_slice(CAT048);
                    let mut last = None;
                    decode(&two, |e| if let Event::Record { block, .. } = e { last = Some(block) });
                    prop_assert_eq!(last, Some(1));
                }
            }

            #[test]
            fn cat048_encode_decode_round_trips(
                sac: u8, sic: u8,
                tod in 0u32..(128 * 86_400),
                rho in 1u16..,
                theta: u16,
                fl in -1500i32..6000,
                address in 0u32..(1 << 24),
                track in 0u16..4096,
                x: i16, y: i16,
                typ in 0u8..8,
                test_target: bool,
            ) {
                let r = cat048::TargetReport {
                    sac, sic,
                    time_of_day_s: Some(tod as f64 / 128.0),
                    descriptor: Some(cat048::Descriptor { typ, test_target, ..Default::default() }),
                    rho_nm: Some(rho as f64 / 256.0),
                    theta_deg: Some(theta as f64 * 360.0 / 65_536.0),
                    flight_level: Some(cat048::FlightLevel { fl: fl as f64 / 4.0, not_validated: false, garbled: false }),
                    address: Some(address),
                    track_number: Some(track),
                    x_nm: Some(x as f64 / 128.0),
                    y_nm: Some(y as f64 / 128.0),
                    ..Default::default()
                };
                let mut out = Vec::new();
                cat048::encode(&r, &mut out);
                let rec = Record::parse(cat048::UAP, &out).unwrap();
                prop_assert_eq!(rec.len, out.len());
                prop_assert_eq!(cat048::decode(&rec).unwrap(), r);
            }

            #[test]
            fn cat021_encode_decode_round_trips(
                sac: u8, sic: u8,
                tod in 0u32..(128 * 86_400),
                lat in -(1i32 << 29)..(1 << 29),
                lon: i32,
                address in 0u32..(1 << 24),
                nic in 0u8..16, nacp in 0u8..16, sil in 0u8..4, version in 0u8..8,
                height in -1000i32..10_000,
            ) {
                let r = cat021::AdsbReport {
                    sac, sic,
                    time_of_day_s: Some(tod as f64 / 128.0),
                    lat_deg: Some(lat as f64 * 180.0 / 1_073_741_824.0),
                    lon_deg: Some(lon as f64 * 180.0 / 1_073_741_824.0),
                    address: Some(address),
                    nucp_or_nic: Some(nic),
                    nacp: Some(nacp),
                    sil: Some(sil),
                    mops_version: Some(version),
                    geometric_height_ft: Some(height as f64 * 6.25),
                    ..Default::default()
                };
                let mut out = Vec::new();
                cat021::encode(&r, &mut out);
                let rec = Record::parse(cat021::UAP, &out).unwrap();
                prop_assert_eq!(cat021::decode(&rec).unwrap(), r);
            }
        }
    }
}
