//! CAT048, monoradar target reports (edition 1.21 and later: the UAP has not changed
//! since). Decoded: I048/010, /140, /020, /040, /070, /090, /220, /161, /042, /200, /170;
//! every other item is sized and skipped. Encoded: the same items, for the simulator;
//! and a received record can have its position items rewritten in place.

use serde_json::{Value, json};

use super::{DecodeError, Format, Record, Uap, be_int, be_uint, put_int, write_fspec};

pub(crate) const CATEGORY: u8 = 48;

const F1: Format = Format::Fixed(1);
pub(crate) const UAP: Uap = &[
    Some(("I048/010", Format::Fixed(2))),
    Some(("I048/140", Format::Fixed(3))),
    Some(("I048/020", Format::Extended(1))),
    Some(("I048/040", Format::Fixed(4))),
    Some(("I048/070", Format::Fixed(2))),
    Some(("I048/090", Format::Fixed(2))),
    Some(("I048/130", Format::Compound(&[F1, F1, F1, F1, F1, F1, F1]))),
    Some(("I048/220", Format::Fixed(3))),
    Some(("I048/240", Format::Fixed(6))),
    Some(("I048/250", Format::Repetitive(8))),
    Some(("I048/161", Format::Fixed(2))),
    Some(("I048/042", Format::Fixed(4))),
    Some(("I048/200", Format::Fixed(4))),
    Some(("I048/170", Format::Extended(1))),
    Some(("I048/210", Format::Fixed(4))),
    Some(("I048/030", Format::Extended(1))),
    Some(("I048/080", Format::Fixed(2))),
    Some(("I048/100", Format::Fixed(4))),
    Some(("I048/110", Format::Fixed(2))),
    Some((
        "I048/120",
        Format::Compound(&[Format::Fixed(2), Format::Repetitive(6)]),
    )),
    Some(("I048/230", Format::Fixed(2))),
    Some(("I048/260", Format::Fixed(7))),
    Some(("I048/055", Format::Fixed(1))),
    Some(("I048/050", Format::Fixed(2))),
    Some(("I048/065", Format::Fixed(1))),
    Some(("I048/060", Format::Fixed(2))),
    Some(("I048/SP", Format::Explicit)),
    Some(("I048/RE", Format::Explicit)),
];

const FRN_010: usize = 1;
const FRN_140: usize = 2;
const FRN_020: usize = 3;
const FRN_040: usize = 4;
const FRN_070: usize = 5;
const FRN_090: usize = 6;
const FRN_220: usize = 8;
const FRN_161: usize = 11;
const FRN_042: usize = 12;
const FRN_200: usize = 13;
const FRN_170: usize = 14;

/// RHO: 1/256 NM.
const RHO_LSB_NM: f64 = 1.0 / 256.0;
/// THETA and headings: 360/2^16 degrees.
const ANGLE16_LSB_DEG: f64 = 360.0 / 65_536.0;
/// Time of day: 1/128 s.
pub(crate) const TOD_LSB_S: f64 = 1.0 / 128.0;
/// Cartesian position: 1/128 NM.
const XY_LSB_NM: f64 = 1.0 / 128.0;
/// Ground speed: 2^-14 NM/s.
const SPEED_LSB_KT: f64 = 3600.0 / 16_384.0;

/// I048/020, first extent and (when present) the first extension's TST bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct Descriptor {
    /// 0 no detection, 1 PSR, 2 SSR, 3 SSR+PSR, 4 Mode S all-call, 5 Mode S roll-call,
    /// 6 all-call + PSR, 7 roll-call + PSR.
    pub(crate) typ: u8,
    pub(crate) simulated: bool,
    pub(crate) rdp_chain_2: bool,
    pub(crate) spi: bool,
    pub(crate) fixed_transponder: bool,
    pub(crate) test_target: bool,
}

/// I048/070.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Mode3A {
    /// The 12-bit code; print it in octal.
    pub(crate) code: u16,
    pub(crate) not_validated: bool,
    pub(crate) garbled: bool,
    pub(crate) smoothed: bool,
}

/// I048/090: flight level in units of 1/4 FL.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FlightLevel {
    pub(crate) fl: f64,
    pub(crate) not_validated: bool,
    pub(crate) garbled: bool,
}

/// One decoded target report.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TargetReport {
    pub(crate) sac: u8,
    pub(crate) sic: u8,
    pub(crate) time_of_day_s: Option<f64>,
    pub(crate) descriptor: Option<Descriptor>,
    /// I048/040: slant range and azimuth.
    pub(crate) rho_nm: Option<f64>,
    pub(crate) theta_deg: Option<f64>,
    pub(crate) mode3a: Option<Mode3A>,
    pub(crate) flight_level: Option<FlightLevel>,
    pub(crate) address: Option<u32>,
    pub(crate) track_number: Option<u16>,
    /// I048/042: x east, y north of the radar.
    pub(crate) x_nm: Option<f64>,
    pub(crate) y_nm: Option<f64>,
    /// I048/200.
    pub(crate) ground_speed_kt: Option<f64>,
    pub(crate) heading_deg: Option<f64>,
    /// I048/170 first extent: CNF (tentative) and RAD.
    pub(crate) track_tentative: Option<bool>,
    pub(crate) track_sensor: Option<u8>,
}

pub fn decode(rec: &Record) -> Result<TargetReport, DecodeError> {
    let i010 = rec
        .item(FRN_010)
        .ok_or(DecodeError::Missing { item: "I048/010" })?;
    let mut r = TargetReport {
        sac: i010[0],
        sic: i010[1],
        time_of_day_s: rec.item(FRN_140).map(|b| be_uint(b) as f64 * TOD_LSB_S),
        ..TargetReport::default()
    };
    if let Some(b) = rec.item(FRN_020) {
        r.descriptor = Some(Descriptor {
            typ: b[0] >> 5,
            simulated: b[0] & 0x10 != 0,
            rdp_chain_2: b[0] & 0x08 != 0,
            spi: b[0] & 0x04 != 0,
            fixed_transponder: b[0] & 0x02 != 0,
            test_target: b.len() > 1 && b[1] & 0x80 != 0,
        });
    }
    if let Some(b) = rec.item(FRN_040) {
        r.rho_nm = Some(be_uint(&b[..2]) as f64 * RHO_LSB_NM);
        r.theta_deg = Some(be_uint(&b[2..]) as f64 * ANGLE16_LSB_DEG);
    }
    if let Some(b) = rec.item(FRN_070) {
        r.mode3a = Some(Mode3A {
            code: u16::from_be_bytes([b[0], b[1]]) & 0x0FFF,
            not_validated: b[0] & 0x80 != 0,
            garbled: b[0] & 0x40 != 0,
            smoothed: b[0] & 0x20 != 0,
        });
    }
    if let Some(b) = rec.item(FRN_090) {
        r.flight_level = Some(FlightLevel {
            fl: be_int(b, 14) as f64 / 4.0,
            not_validated: b[0] & 0x80 != 0,
            garbled: b[0] & 0x40 != 0,
        });
    }
    r.address = rec.item(FRN_220).map(|b| be_uint(b) as u32);
    r.track_number = rec.item(FRN_161).map(|b| (be_uint(b) & 0x0FFF) as u16);
    if let Some(b) = rec.item(FRN_042) {
        r.x_nm = Some(be_int(&b[..2], 16) as f64 * XY_LSB_NM);
        r.y_nm = Some(be_int(&b[2..], 16) as f64 * XY_LSB_NM);
    }
    if let Some(b) = rec.item(FRN_200) {
        r.ground_speed_kt = Some(be_uint(&b[..2]) as f64 * SPEED_LSB_KT);
        r.heading_deg = Some(be_uint(&b[2..]) as f64 * ANGLE16_LSB_DEG);
    }
    if let Some(b) = rec.item(FRN_170) {
        r.track_tentative = Some(b[0] & 0x80 != 0);
        r.track_sensor = Some((b[0] >> 5) & 0x03);
    }
    Ok(r)
}

/// Encodes the report's present items as one record.
pub(crate) fn encode(r: &TargetReport, out: &mut Vec<u8>) {
    let mut frns = vec![FRN_010];
    let mut body = vec![r.sac, r.sic];
    if let Some(t) = r.time_of_day_s {
        frns.push(FRN_140);
        put_int(&mut body, tod_units(t), 3);
    }
    if let Some(d) = r.descriptor {
        frns.push(FRN_020);
        let first = (d.typ & 7) << 5
            | (d.simulated as u8) << 4
            | (d.rdp_chain_2 as u8) << 3
            | (d.spi as u8) << 2
            | (d.fixed_transponder as u8) << 1;
        if d.test_target {
            body.extend_from_slice(&[first | 1, 0x80]);
        } else {
            body.push(first);
        }
    }
    if let (Some(rho), Some(theta)) = (r.rho_nm, r.theta_deg) {
        frns.push(FRN_040);
        body.extend_from_slice(&polar_octets(rho, theta));
    }
    if let Some(m) = r.mode3a {
        frns.push(FRN_070);
        let flags =
            (m.not_validated as u16) << 15 | (m.garbled as u16) << 14 | (m.smoothed as u16) << 13;
        body.extend_from_slice(&(flags | (m.code & 0x0FFF)).to_be_bytes());
    }
    if let Some(f) = r.flight_level {
        frns.push(FRN_090);
        let v = ((f.fl * 4.0).round() as i64 & 0x3FFF) as u16
            | (f.not_validated as u16) << 15
            | (f.garbled as u16) << 14;
        body.extend_from_slice(&v.to_be_bytes());
    }
    if let Some(a) = r.address {
        frns.push(FRN_220);
        put_int(&mut body, (a & 0xFF_FFFF) as i64, 3);
    }
    if let Some(n) = r.track_number {
        frns.push(FRN_161);
        body.extend_from_slice(&(n & 0x0FFF).to_be_bytes());
    }
    if let (Some(x), Some(y)) = (r.x_nm, r.y_nm) {
        frns.push(FRN_042);
        body.extend_from_slice(&cartesian_octets(x, y));
    }
    if let (Some(v), Some(h)) = (r.ground_speed_kt, r.heading_deg) {
        frns.push(FRN_200);
        put_int(
            &mut body,
            (v / SPEED_LSB_KT).round().clamp(0.0, 65_535.0) as i64,
            2,
        );
        put_int(&mut body, angle16(h), 2);
    }
    if let (Some(cnf), Some(rad)) = (r.track_tentative, r.track_sensor) {
        frns.push(FRN_170);
        body.push((cnf as u8) << 7 | (rad & 3) << 5);
    }
    write_fspec(out, &frns);
    out.extend_from_slice(&body);
}

/// Rewrites I048/040 (and I048/042 when the record has it) of a received record in
/// place; every other octet is left as received.
pub(crate) fn rewrite_position(record: &mut [u8], parsed: &Record, rho_nm: f64, theta_deg: f64) {
    if let Some(span) = parsed.span(FRN_040) {
        record[span].copy_from_slice(&polar_octets(rho_nm, theta_deg));
    }
    if let Some(span) = parsed.span(FRN_042) {
        let (s, c) = theta_deg.to_radians().sin_cos();
        record[span].copy_from_slice(&cartesian_octets(rho_nm * s, rho_nm * c));
    }
}

fn tod_units(t: f64) -> i64 {
    ((t / TOD_LSB_S).round() as i64).rem_euclid(128 * 86_400)
}

fn angle16(deg: f64) -> i64 {
    ((deg / ANGLE16_LSB_DEG).round() as i64).rem_euclid(65_536)
}

/// RHO is kept at one LSB at least: a plot at the antenna is not a plot.
fn polar_octets(rho_nm: f64, theta_deg: f64) -> [u8; 4] {
    let rho = (rho_nm / RHO_LSB_NM).round().clamp(1.0, 65_535.0) as u16;
    let theta = angle16(theta_deg) as u16;
    let [a, b] = rho.to_be_bytes();
    let [c, d] = theta.to_be_bytes();
    [a, b, c, d]
}

fn cartesian_octets(x_nm: f64, y_nm: f64) -> [u8; 4] {
    let q = |v: f64| ((v / XY_LSB_NM).round().clamp(-32_768.0, 32_767.0) as i16).to_be_bytes();
    let [a, b] = q(x_nm);
    let [c, d] = q(y_nm);
    [a, b, c, d]
}

impl TargetReport {
    /// The report as JSON, items keyed like the specification (`I040: {RHO, THETA}`).
    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        m.insert("category".into(), json!(CATEGORY));
        m.insert("I010".into(), json!({"SAC": self.sac, "SIC": self.sic}));
        if let Some(t) = self.time_of_day_s {
            m.insert("I140".into(), json!({"ToD": t}));
        }
        if let Some(d) = self.descriptor {
            m.insert(
                "I020".into(),
                json!({"TYP": d.typ, "SIM": d.simulated as u8, "RDP": d.rdp_chain_2 as u8,
                       "SPI": d.spi as u8, "RAB": d.fixed_transponder as u8, "TST": d.test_target as u8}),
            );
        }
        if let (Some(rho), Some(theta)) = (self.rho_nm, self.theta_deg) {
            m.insert("I040".into(), json!({"RHO": rho, "THETA": theta}));
        }
        if let Some(c) = self.mode3a {
            m.insert(
                "I070".into(),
                json!({"V": c.not_validated as u8, "G": c.garbled as u8, "L": c.smoothed as u8,
                       "Mode3A": format!("{:04o}", c.code)}),
            );
        }
        if let Some(f) = self.flight_level {
            m.insert(
                "I090".into(),
                json!({"V": f.not_validated as u8, "G": f.garbled as u8, "FL": f.fl}),
            );
        }
        if let Some(a) = self.address {
            m.insert("I220".into(), json!({"ACAddr": format!("{a:06X}")}));
        }
        if let Some(n) = self.track_number {
            m.insert("I161".into(), json!({"Tn": n}));
        }
        if let (Some(x), Some(y)) = (self.x_nm, self.y_nm) {
            m.insert("I042".into(), json!({"X": x, "Y": y}));
        }
        if let (Some(v), Some(h)) = (self.ground_speed_kt, self.heading_deg) {
            m.insert("I200".into(), json!({"CGS": v, "CHdg": h}));
        }
        if let (Some(cnf), Some(rad)) = (self.track_tentative, self.track_sensor) {
            m.insert("I170".into(), json!({"CNF": cnf as u8, "RAD": rad}));
        }
        Value::Object(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::asterix::{blocks, records};

    /// The one-record sample shipped with the capture.
    const SAMPLE: &[u8] = include_bytes!("../../tests/data/asterix/cat048.raw");

    #[test]
    fn decodes_the_real_sample_record() {
        let block = blocks(SAMPLE).next().unwrap().unwrap();
        assert_eq!(block.category, 48);
        let recs: Vec<_> = records(UAP, block.records).collect();
        assert_eq!(recs.len(), 1);
        let rec = recs[0].as_ref().unwrap();
        assert_eq!(rec.len, block.records.len());
        let r = decode(rec).unwrap();
        // The values asterix-decoder prints for this record.
        assert_eq!((r.sac, r.sic), (25, 201));
        assert_eq!(r.time_of_day_s, Some(27354.6015625));
        assert_eq!(r.descriptor.unwrap().typ, 5);
        assert_eq!(r.rho_nm, Some(197.68359375));
        assert_eq!(r.theta_deg, Some(340.13671875));
        assert_eq!(format!("{:04o}", r.mode3a.unwrap().code), "1000");
        assert_eq!(r.flight_level.unwrap().fl, 330.0);
        assert_eq!(r.address, Some(0x3C660C));
        assert_eq!(r.track_number, Some(3563));
        assert_eq!(r.ground_speed_kt, Some(434.3994140625));
        assert_eq!(r.heading_deg, Some(124.002685546875));
        assert_eq!(r.track_sensor, Some(2));
    }

    #[test]
    fn encode_then_decode_is_identity_on_wire_values() {
        let block = blocks(SAMPLE).next().unwrap().unwrap();
        let rec = records(UAP, block.records).next().unwrap().unwrap();
        let r = decode(&rec).unwrap();
        let mut out = Vec::new();
        encode(&r, &mut out);
        let again = decode(&Record::parse(UAP, &out).unwrap()).unwrap();
        assert_eq!(again, r);
    }

    #[test]
    fn rewrite_changes_only_the_position() {
        let block = blocks(SAMPLE).next().unwrap().unwrap();
        let rec = records(UAP, block.records).next().unwrap().unwrap();
        let mut bytes = rec.bytes().to_vec();
        rewrite_position(&mut bytes, &rec, 100.5, 10.0);
        let after = Record::parse(UAP, &bytes).unwrap();
        let (a, b) = (decode(&rec).unwrap(), decode(&after).unwrap());
        assert_eq!(b.rho_nm, Some(100.5));
        assert!((b.theta_deg.unwrap() - 10.0).abs() < ANGLE16_LSB_DEG);
        assert_eq!(
            TargetReport {
                rho_nm: a.rho_nm,
                theta_deg: a.theta_deg,
                ..b
            },
            a
        );
        let changed: Vec<usize> = (0..bytes.len())
            .filter(|&i| bytes[i] != rec.bytes()[i])
            .collect();
        let span = rec.span(FRN_040).unwrap();
        assert!(changed.iter().all(|i| span.contains(i)), "{changed:?}");
    }
}
