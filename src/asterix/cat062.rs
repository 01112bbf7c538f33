//! CAT062, system track data (edition 1.18 and later), encoded for downstream trackers:
//! I062/010, /015, /070, /105 (WGS84) and/or /100 (Cartesian), /185, /380 address,
//! /040 track number, /080 track status, /136 measured flight level.

use super::{put_int, write_fspec};

pub(crate) const CATEGORY: u8 = 62;

/// One fused, corrected track as sent.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SystemTrack {
    pub(crate) track_number: u16,
    pub(crate) time_of_day_s: f64,
    pub(crate) lat_lon_deg: Option<(f64, f64)>,
    /// East, north of the system reference point (the flat frame's origin).
    pub(crate) xy_m: Option<(f64, f64)>,
    pub(crate) vx_mps: f64,
    pub(crate) vy_mps: f64,
    pub(crate) flight_level: Option<f64>,
    pub(crate) address: Option<u32>,
}

/// I062/105: 180/2^25 degrees.
pub(crate) const LAT_LON_LSB_DEG: f64 = 180.0 / 33_554_432.0;
/// I062/100: 0.5 m.
pub(crate) const XY_LSB_M: f64 = 0.5;
/// I062/185: 0.25 m/s.
pub(crate) const V_LSB_MPS: f64 = 0.25;

/// Encodes one track as a record: `sac`/`sic` and `service` identify the sender.
pub(crate) fn encode(t: &SystemTrack, sac: u8, sic: u8, service: u8, out: &mut Vec<u8>) {
    let mut frns = vec![1, 3, 4];
    let mut body = vec![sac, sic, service];
    put_int(
        &mut body,
        ((t.time_of_day_s * 128.0).round() as i64).rem_euclid(128 * 86_400),
        3,
    );
    if let Some((lat, lon)) = t.lat_lon_deg {
        frns.push(5);
        put_int(&mut body, (lat / LAT_LON_LSB_DEG).round() as i64, 4);
        put_int(&mut body, (lon / LAT_LON_LSB_DEG).round() as i64, 4);
    }
    if let Some((x, y)) = t.xy_m {
        frns.push(6);
        let q = |v: f64| (v / XY_LSB_M).round().clamp(-8_388_608.0, 8_388_607.0) as i64;
        put_int(&mut body, q(x), 3);
        put_int(&mut body, q(y), 3);
    }
    frns.push(7);
    let v = |v: f64| (v / V_LSB_MPS).round().clamp(-32_768.0, 32_767.0) as i64;
    put_int(&mut body, v(t.vx_mps), 2);
    put_int(&mut body, v(t.vy_mps), 2);
    if let Some(a) = t.address {
        frns.push(11);
        // Primary subfield: ADR only.
        body.push(0x80);
        put_int(&mut body, (a & 0xFF_FFFF) as i64, 3);
    }
    frns.push(12);
    body.extend_from_slice(&t.track_number.to_be_bytes());
    frns.push(13);
    // Multisensor, confirmed, no further extent.
    body.push(0);
    if let Some(fl) = t.flight_level {
        frns.push(17);
        put_int(
            &mut body,
            (fl * 4.0).round().clamp(-1_500.0 * 4.0, 1_500.0 * 4.0) as i64,
            2,
        );
    }
    write_fspec(out, &frns);
    out.extend_from_slice(&body);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::asterix::{Format, Record, Uap, be_int, be_uint};

    /// Sizing only, to read back what [`encode`] writes.
    const UAP: Uap = &[
        Some(("I062/010", Format::Fixed(2))),
        None,
        Some(("I062/015", Format::Fixed(1))),
        Some(("I062/070", Format::Fixed(3))),
        Some(("I062/105", Format::Fixed(8))),
        Some(("I062/100", Format::Fixed(6))),
        Some(("I062/185", Format::Fixed(4))),
        Some(("I062/210", Format::Fixed(2))),
        Some(("I062/060", Format::Fixed(2))),
        Some(("I062/245", Format::Fixed(7))),
        Some(("I062/380", Format::Compound(&[Format::Fixed(3)]))),
        Some(("I062/040", Format::Fixed(2))),
        Some(("I062/080", Format::Extended(1))),
        Some(("I062/290", Format::Compound(&[]))),
        Some(("I062/200", Format::Fixed(1))),
        Some(("I062/295", Format::Compound(&[]))),
        Some(("I062/136", Format::Fixed(2))),
    ];

    #[test]
    fn encoded_track_reads_back() {
        let t = SystemTrack {
            track_number: 4242,
            time_of_day_s: 3_600.25,
            lat_lon_deg: Some((48.5, -2.25)),
            xy_m: Some((-120_000.5, 35_000.0)),
            vx_mps: -210.25,
            vy_mps: 14.5,
            flight_level: Some(350.0),
            address: Some(0xABCDEF),
        };
        let mut out = Vec::new();
        encode(&t, 0, 1, 7, &mut out);
        let rec = Record::parse(UAP, &out).unwrap();
        assert_eq!(rec.len, out.len());
        assert_eq!(rec.item(1), Some(&[0u8, 1][..]));
        assert_eq!(rec.item(3), Some(&[7u8][..]));
        assert_eq!(be_uint(rec.item(4).unwrap()) as f64 / 128.0, 3_600.25);
        let p = rec.item(5).unwrap();
        let close = |a: f64, b: f64| assert!((a - b).abs() <= LAT_LON_LSB_DEG / 2.0, "{a} {b}");
        close(be_int(&p[..4], 32) as f64 * LAT_LON_LSB_DEG, 48.5);
        close(be_int(&p[4..], 32) as f64 * LAT_LON_LSB_DEG, -2.25);
        let xy = rec.item(6).unwrap();
        assert_eq!(be_int(&xy[..3], 24) as f64 * XY_LSB_M, -120_000.5);
        let v = rec.item(7).unwrap();
        assert_eq!(be_int(&v[..2], 16) as f64 * V_LSB_MPS, -210.25);
        assert_eq!(rec.item(11), Some(&[0x80u8, 0xAB, 0xCD, 0xEF][..]));
        assert_eq!(be_uint(rec.item(12).unwrap()), 4242);
        assert_eq!(be_int(rec.item(17).unwrap(), 16) as f64 / 4.0, 350.0);
    }
}
