//! CAT034, monoradar service messages (edition 1.27 and later). Decoded: I034/010,
//! /000 message type, /030 time of day, /020 sector azimuth, /041 antenna rotation
//! period, /120 the radar's own site position, /090 its collimation error (the station's
//! own range and azimuth bias estimate, served beside gridlock's). Other items are sized
//! and skipped.

use serde_json::{Value, json};

use super::{DecodeError, Format, Record, Uap, be_int, be_uint};

pub(crate) const CATEGORY: u8 = 34;

const F1: Format = Format::Fixed(1);
const SPARE: Format = Format::Spare;
pub(crate) const UAP: Uap = &[
    Some(("I034/010", Format::Fixed(2))),
    Some(("I034/000", Format::Fixed(1))),
    Some(("I034/030", Format::Fixed(3))),
    Some(("I034/020", Format::Fixed(1))),
    Some(("I034/041", Format::Fixed(2))),
    Some((
        "I034/050",
        Format::Compound(&[F1, SPARE, SPARE, F1, F1, Format::Fixed(2)]),
    )),
    Some((
        "I034/060",
        Format::Compound(&[F1, SPARE, SPARE, F1, F1, F1]),
    )),
    Some(("I034/070", Format::Repetitive(2))),
    Some(("I034/100", Format::Fixed(8))),
    Some(("I034/110", Format::Fixed(1))),
    Some(("I034/120", Format::Fixed(8))),
    Some(("I034/090", Format::Fixed(2))),
    Some(("I034/RE", Format::Explicit)),
    Some(("I034/SP", Format::Explicit)),
];

/// I034/000.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum MessageType {
    NorthMarker,
    SectorCrossing,
    GeographicalFiltering,
    JammingStrobe,
    Other(u8),
}

impl MessageType {
    fn from_code(c: u8) -> MessageType {
        match c {
            1 => MessageType::NorthMarker,
            2 => MessageType::SectorCrossing,
            3 => MessageType::GeographicalFiltering,
            4 => MessageType::JammingStrobe,
            c => MessageType::Other(c),
        }
    }

    pub fn code(self) -> u8 {
        match self {
            MessageType::NorthMarker => 1,
            MessageType::SectorCrossing => 2,
            MessageType::GeographicalFiltering => 3,
            MessageType::JammingStrobe => 4,
            MessageType::Other(c) => c,
        }
    }
}

/// I034/120: the radar's site as it reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SitePosition {
    pub(crate) height_m: f64,
    pub(crate) lat_deg: f64,
    pub(crate) lon_deg: f64,
}

/// I034/090: the radar's own estimate of its systematic errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Collimation {
    pub(crate) range_error_nm: f64,
    pub(crate) azimuth_error_deg: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ServiceMessage {
    pub(crate) sac: u8,
    pub(crate) sic: u8,
    pub(crate) message_type: MessageType,
    pub(crate) time_of_day_s: Option<f64>,
    pub(crate) sector_azimuth_deg: Option<f64>,
    pub(crate) rotation_period_s: Option<f64>,
    pub(crate) site: Option<SitePosition>,
    pub(crate) collimation: Option<Collimation>,
}

const WGS84_LSB_23_DEG: f64 = 180.0 / 8_388_608.0;

pub fn decode(rec: &Record) -> Result<ServiceMessage, DecodeError> {
    let i010 = rec
        .item(1)
        .ok_or(DecodeError::Missing { item: "I034/010" })?;
    let i000 = rec
        .item(2)
        .ok_or(DecodeError::Missing { item: "I034/000" })?;
    Ok(ServiceMessage {
        sac: i010[0],
        sic: i010[1],
        message_type: MessageType::from_code(i000[0]),
        time_of_day_s: rec.item(3).map(|b| be_uint(b) as f64 / 128.0),
        sector_azimuth_deg: rec.item(4).map(|b| b[0] as f64 * 360.0 / 256.0),
        rotation_period_s: rec.item(5).map(|b| be_uint(b) as f64 / 128.0),
        site: rec.item(11).map(|b| SitePosition {
            height_m: be_int(&b[..2], 16) as f64,
            lat_deg: be_int(&b[2..5], 24) as f64 * WGS84_LSB_23_DEG,
            lon_deg: be_int(&b[5..], 24) as f64 * WGS84_LSB_23_DEG,
        }),
        collimation: rec.item(12).map(|b| Collimation {
            range_error_nm: (b[0] as i8) as f64 / 128.0,
            azimuth_error_deg: (b[1] as i8) as f64 * 360.0 / 16_384.0,
        }),
    })
}

impl ServiceMessage {
    /// The message as JSON, items keyed like the specification.
    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        m.insert("category".into(), json!(CATEGORY));
        m.insert("I010".into(), json!({"SAC": self.sac, "SIC": self.sic}));
        m.insert("I000".into(), json!({"MsgTyp": self.message_type.code()}));
        if let Some(t) = self.time_of_day_s {
            m.insert("I030".into(), json!({"ToD": t}));
        }
        if let Some(a) = self.sector_azimuth_deg {
            m.insert("I020".into(), json!({"Azi": a}));
        }
        if let Some(p) = self.rotation_period_s {
            m.insert("I041".into(), json!({"RotS": p}));
        }
        if let Some(s) = self.site {
            m.insert(
                "I120".into(),
                json!({"Height": s.height_m, "LAT": s.lat_deg, "Lon": s.lon_deg}),
            );
        }
        if let Some(c) = self.collimation {
            m.insert(
                "I090".into(),
                json!({"RngErr": c.range_error_nm, "AziErr": c.azimuth_error_deg}),
            );
        }
        Value::Object(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::asterix::{blocks, records};

    const SAMPLE: &[u8] = include_bytes!("../../tests/data/asterix/cat034.raw");

    #[test]
    fn decodes_the_real_sample_record() {
        let block = blocks(SAMPLE).next().unwrap().unwrap();
        let rec = records(UAP, block.records).next().unwrap().unwrap();
        assert_eq!(rec.len, block.records.len());
        let m = decode(&rec).unwrap();
        // The values asterix-decoder prints for this record.
        assert_eq!((m.sac, m.sic), (25, 14));
        assert_eq!(m.message_type, MessageType::SectorCrossing);
        assert_eq!(m.time_of_day_s, Some(29906.3359375));
        assert_eq!(m.sector_azimuth_deg, Some(90.0));
    }

    #[test]
    fn collimation_and_site_are_signed() {
        // FSPEC: FRN 1, 2 and FX; then FRN 11 and 12.
        let mut data = vec![0xC1, 0x18, 25, 1, 1];
        data.extend_from_slice(&[0xFF, 0x9C, 0x1C, 0x71, 0xC7, 0xF8, 0xE3, 0x8E]);
        data.extend_from_slice(&[0xFE, 0x10]);
        let rec = Record::parse(UAP, &data).unwrap();
        let m = decode(&rec).unwrap();
        let site = m.site.unwrap();
        assert_eq!(site.height_m, -100.0);
        assert!((site.lat_deg - 40.0).abs() < 1e-4, "{site:?}");
        assert!((site.lon_deg + 10.0).abs() < 1e-4, "{site:?}");
        let c = m.collimation.unwrap();
        assert_eq!(c.range_error_nm, -2.0 / 128.0);
        assert_eq!(c.azimuth_error_deg, 16.0 * 360.0 / 16_384.0);
    }
}
