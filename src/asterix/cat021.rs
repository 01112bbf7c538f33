//! CAT021, ADS-B target reports (edition 2.x): the GPS positions that calibrate the
//! master. Decoded: I021/010, /040, /071 or /073 time, /130 or /131 position, /080
//! address, /090 quality, /210 MOPS version, /140 or /145 height; every other item is
//! sized and skipped. Encoded: the same items, for the simulator.

use crate::domain::{Indicator, Shortfall};
use serde_json::{Value, json};

use super::{DecodeError, Format, Record, Uap, be_int, be_uint, put_int, write_fspec};

pub(crate) const CATEGORY: u8 = 21;

const F1: Format = Format::Fixed(1);
const F2: Format = Format::Fixed(2);
pub(crate) const UAP: Uap = &[
    Some(("I021/010", Format::Fixed(2))),
    Some(("I021/040", Format::Extended(1))),
    Some(("I021/161", F2)),
    Some(("I021/015", F1)),
    Some(("I021/071", Format::Fixed(3))),
    Some(("I021/130", Format::Fixed(6))),
    Some(("I021/131", Format::Fixed(8))),
    Some(("I021/072", Format::Fixed(3))),
    Some(("I021/150", F2)),
    Some(("I021/151", F2)),
    Some(("I021/080", Format::Fixed(3))),
    Some(("I021/073", Format::Fixed(3))),
    Some(("I021/074", Format::Fixed(4))),
    Some(("I021/075", Format::Fixed(3))),
    Some(("I021/076", Format::Fixed(4))),
    Some(("I021/140", F2)),
    Some(("I021/090", Format::Extended(1))),
    Some(("I021/210", F1)),
    Some(("I021/070", F2)),
    Some(("I021/230", F2)),
    Some(("I021/145", F2)),
    Some(("I021/152", F2)),
    Some(("I021/200", F1)),
    Some(("I021/155", F2)),
    Some(("I021/157", F2)),
    Some(("I021/160", Format::Fixed(4))),
    Some(("I021/165", F2)),
    Some(("I021/077", Format::Fixed(3))),
    Some(("I021/170", Format::Fixed(6))),
    Some(("I021/020", F1)),
    Some(("I021/220", Format::Compound(&[F2, F2, F2, F1]))),
    Some(("I021/146", F2)),
    Some(("I021/148", F2)),
    Some((
        "I021/110",
        Format::Compound(&[Format::Extended(1), Format::Repetitive(15)]),
    )),
    Some(("I021/016", F1)),
    Some(("I021/008", F1)),
    Some(("I021/271", Format::Extended(1))),
    Some(("I021/132", F1)),
    Some(("I021/250", Format::Repetitive(8))),
    Some(("I021/260", Format::Fixed(7))),
    Some(("I021/400", F1)),
    Some(("I021/295", Format::Compound(&[F1; 23]))),
    None,
    None,
    None,
    None,
    None,
    Some(("I021/RE", Format::Explicit)),
    Some(("I021/SP", Format::Explicit)),
];

const FRN_010: usize = 1;
const FRN_040: usize = 2;
const FRN_071: usize = 5;
const FRN_130: usize = 6;
const FRN_131: usize = 7;
const FRN_080: usize = 11;
const FRN_073: usize = 12;
const FRN_140: usize = 16;
const FRN_090: usize = 17;
const FRN_210: usize = 18;
const FRN_145: usize = 21;

const LSB_23_DEG: f64 = 180.0 / 8_388_608.0;
const LSB_30_DEG: f64 = 180.0 / 1_073_741_824.0;
/// I021/140: 6.25 ft.
const HEIGHT_LSB_FT: f64 = 6.25;

/// One decoded ADS-B report.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AdsbReport {
    pub(crate) sac: u8,
    pub(crate) sic: u8,
    /// I040: simulated or test target (first extension), which never calibrates anything.
    pub(crate) simulated: bool,
    pub(crate) test_target: bool,
    /// I071 (time of applicability for position), else I073 (time of reception).
    pub(crate) time_of_day_s: Option<f64>,
    /// I131 (high resolution), else I130.
    pub(crate) lat_deg: Option<f64>,
    pub(crate) lon_deg: Option<f64>,
    pub(crate) address: Option<u32>,
    /// I090: NUCp (MOPS version 0) or NIC (later) in the first octet, NACp in the first
    /// extension.
    pub(crate) nucp_or_nic: Option<u8>,
    pub(crate) nacp: Option<u8>,
    /// I090 first extension: the source integrity level (0-3).
    pub(crate) sil: Option<u8>,
    /// I210 VN: 0 DO-260, 1 DO-260A, 2 DO-260B, 3 DO-260C.
    pub(crate) mops_version: Option<u8>,
    /// I140: geometric height, feet.
    pub(crate) geometric_height_ft: Option<f64>,
    /// I145: flight level.
    pub(crate) flight_level: Option<f64>,
}

pub fn decode(rec: &Record) -> Result<AdsbReport, DecodeError> {
    let i010 = rec
        .item(FRN_010)
        .ok_or(DecodeError::Missing { item: "I021/010" })?;
    let mut r = AdsbReport {
        sac: i010[0],
        sic: i010[1],
        ..AdsbReport::default()
    };
    if let Some(b) = rec.item(FRN_040)
        && b.len() > 1
    {
        r.simulated = b[1] & 0x20 != 0;
        r.test_target = b[1] & 0x10 != 0;
    }
    r.time_of_day_s = rec
        .item(FRN_071)
        .or_else(|| rec.item(FRN_073))
        .map(|b| be_uint(b) as f64 / 128.0);
    if let Some(b) = rec.item(FRN_131) {
        r.lat_deg = Some(be_int(&b[..4], 32) as f64 * LSB_30_DEG);
        r.lon_deg = Some(be_int(&b[4..], 32) as f64 * LSB_30_DEG);
    } else if let Some(b) = rec.item(FRN_130) {
        r.lat_deg = Some(be_int(&b[..3], 24) as f64 * LSB_23_DEG);
        r.lon_deg = Some(be_int(&b[3..], 24) as f64 * LSB_23_DEG);
    }
    r.address = rec.item(FRN_080).map(|b| be_uint(b) as u32);
    if let Some(b) = rec.item(FRN_090) {
        r.nucp_or_nic = Some((b[0] >> 1) & 0x0F);
        r.nacp = b.get(1).map(|x| (x >> 1) & 0x0F);
        r.sil = b.get(1).map(|x| (x >> 5) & 0x03);
    }
    r.mops_version = rec.item(FRN_210).map(|b| (b[0] >> 3) & 0x07);
    r.geometric_height_ft = rec
        .item(FRN_140)
        .map(|b| be_int(b, 16) as f64 * HEIGHT_LSB_FT);
    r.flight_level = rec.item(FRN_145).map(|b| be_int(b, 16) as f64 / 4.0);
    Ok(r)
}

/// Encodes the report's present items as one record (I131 for the position).
pub(crate) fn encode(r: &AdsbReport, out: &mut Vec<u8>) {
    let mut frns = vec![FRN_010, FRN_040];
    let mut body = vec![r.sac, r.sic];
    // ATP 0 (24-bit address), ARC 1 (25 ft), first extension with SIM/TST.
    body.push(0b0010_0001);
    body.push((r.simulated as u8) << 5 | (r.test_target as u8) << 4);
    if let Some(t) = r.time_of_day_s {
        frns.push(FRN_071);
        put_int(
            &mut body,
            ((t * 128.0).round() as i64).rem_euclid(128 * 86_400),
            3,
        );
    }
    if let (Some(lat), Some(lon)) = (r.lat_deg, r.lon_deg) {
        frns.push(FRN_131);
        put_int(&mut body, (lat / LSB_30_DEG).round() as i64, 4);
        put_int(&mut body, (lon / LSB_30_DEG).round() as i64, 4);
    }
    if let Some(a) = r.address {
        frns.push(FRN_080);
        put_int(&mut body, (a & 0xFF_FFFF) as i64, 3);
    }
    if let Some(h) = r.geometric_height_ft {
        frns.push(FRN_140);
        put_int(&mut body, (h / HEIGHT_LSB_FT).round() as i64, 2);
    }
    if r.nucp_or_nic.is_some() || r.nacp.is_some() {
        frns.push(FRN_090);
        let first = (r.nucp_or_nic.unwrap_or(0) & 0x0F) << 1;
        match r.nacp {
            Some(n) => body.extend_from_slice(&[
                first | 1,
                (r.sil.unwrap_or(0) & 0x03) << 5 | (n & 0x0F) << 1,
            ]),
            None => body.push(first),
        }
    }
    if let Some(v) = r.mops_version {
        frns.push(FRN_210);
        body.push((v & 7) << 3);
    }
    if let Some(fl) = r.flight_level {
        frns.push(FRN_145);
        put_int(&mut body, (fl * 4.0).round() as i64, 2);
    }
    write_fspec(out, &frns);
    out.extend_from_slice(&body);
}

/// The 95% horizontal position bound a quality figure promises, metres: NACp's EPU
/// (DO-260A/B) or NUCp's HFOM/R_C (DO-260). `None` when it promises nothing useful.
pub(crate) fn position_bound_m(report: &AdsbReport) -> Option<f64> {
    const NACP_EPU_M: [f64; 12] = [
        f64::NAN,
        18_520.0,
        7_408.0,
        3_704.0,
        1_852.0,
        926.0,
        555.6,
        185.2,
        92.6,
        30.0,
        10.0,
        3.0,
    ];
    const NUCP_RC_M: [f64; 10] = [
        f64::NAN,
        18_520.0,
        9_260.0,
        1_852.0,
        926.0,
        463.0,
        185.2,
        92.6,
        10.0,
        3.0,
    ];
    let v = match (report.mops_version, report.nacp) {
        (Some(1..), Some(n)) => NACP_EPU_M.get(n as usize).copied(),
        _ => NUCP_RC_M.get(report.nucp_or_nic? as usize).copied(),
    }?;
    v.is_finite().then_some(v)
}

/// The minimum quality a report must show to be a reference (`asterix.min_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct MinQuality {
    pub(crate) nacp: u8,
    pub(crate) nucp: u8,
    pub(crate) nic: u8,
    pub(crate) sil: u8,
}

/// The first indicator below its minimum, `None` when the report meets them all: from
/// MOPS version 1 on NACp, NIC and SIL, for version 0 or an unknown version NUCp. An
/// indicator the report does not carry counts as 0 (the standard's "unknown"), and one
/// that promises no position bound at all (NACp or NUCp 0) never passes.
pub(crate) fn shortfall(report: &AdsbReport, min: &MinQuality) -> Option<Shortfall> {
    let below = |indicator, value: Option<u8>, minimum: u8| {
        let value = value.unwrap_or(0);
        (value < minimum).then_some(Shortfall {
            indicator,
            value,
            minimum,
        })
    };
    match report.mops_version {
        Some(1..) => below(Indicator::Nacp, report.nacp, min.nacp.max(1))
            .or_else(|| below(Indicator::Nic, report.nucp_or_nic, min.nic))
            .or_else(|| below(Indicator::Sil, report.sil, min.sil)),
        _ => below(Indicator::Nucp, report.nucp_or_nic, min.nucp.max(1)),
    }
}

impl AdsbReport {
    /// The report as JSON, items keyed like the specification.
    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        m.insert("category".into(), json!(CATEGORY));
        m.insert("I010".into(), json!({"SAC": self.sac, "SIC": self.sic}));
        m.insert(
            "I040".into(),
            json!({"SIM": self.simulated as u8, "TST": self.test_target as u8}),
        );
        if let Some(t) = self.time_of_day_s {
            m.insert("time_of_day_s".into(), json!(t));
        }
        if let (Some(lat), Some(lon)) = (self.lat_deg, self.lon_deg) {
            m.insert("position".into(), json!({"lat": lat, "lon": lon}));
        }
        if let Some(a) = self.address {
            m.insert("I080".into(), json!({"TAddr": format!("{a:06X}")}));
        }
        if let Some(n) = self.nucp_or_nic {
            let mut q = json!({"NUCp_or_NIC": n});
            if let Some(a) = self.nacp {
                q["NACp"] = json!(a);
            }
            if let Some(l) = self.sil {
                q["SIL"] = json!(l);
            }
            m.insert("I090".into(), q);
        }
        if let Some(v) = self.mops_version {
            m.insert("I210".into(), json!({"VN": v}));
        }
        if let Some(h) = self.geometric_height_ft {
            m.insert("I140".into(), json!({"GH": h}));
        }
        if let Some(fl) = self.flight_level {
            m.insert("I145".into(), json!({"FL": fl}));
        }
        Value::Object(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> AdsbReport {
        AdsbReport {
            sac: 25,
            sic: 50,
            simulated: false,
            test_target: false,
            time_of_day_s: Some(43_210.5),
            lat_deg: Some(48.8566),
            lon_deg: Some(2.3522),
            address: Some(0x3C660C),
            nucp_or_nic: Some(8),
            nacp: Some(10),
            sil: Some(3),
            mops_version: Some(2),
            geometric_height_ft: Some(35_000.0),
            flight_level: Some(340.25),
        }
    }

    #[test]
    fn encode_then_decode() {
        let r = sample();
        let mut out = Vec::new();
        encode(&r, &mut out);
        let rec = Record::parse(UAP, &out).unwrap();
        assert_eq!(rec.len, out.len());
        let d = decode(&rec).unwrap();
        assert!((d.lat_deg.unwrap() - 48.8566).abs() < 2.0 * LSB_30_DEG);
        assert!((d.lon_deg.unwrap() - 2.3522).abs() < 2.0 * LSB_30_DEG);
        assert_eq!(
            AdsbReport {
                lat_deg: r.lat_deg,
                lon_deg: r.lon_deg,
                ..d
            },
            r
        );
    }

    #[test]
    fn quality_follows_the_mops_version() {
        let min = MinQuality {
            nacp: 8,
            nucp: 5,
            nic: 5,
            sil: 1,
        };
        let fails = |r: &AdsbReport| shortfall(r, &min).map(|s| (s.indicator, s.value));
        let mut r = sample();
        assert_eq!(fails(&r), None);
        assert_eq!(position_bound_m(&r), Some(10.0));
        r.sil = Some(0);
        assert_eq!(fails(&r), Some((Indicator::Sil, 0)));
        r.sil = Some(2);
        r.nucp_or_nic = Some(4);
        assert_eq!(fails(&r), Some((Indicator::Nic, 4)));
        r.nucp_or_nic = Some(8);
        r.nacp = Some(7);
        assert_eq!(fails(&r), Some((Indicator::Nacp, 7)));
        r.mops_version = Some(0);
        assert_eq!(fails(&r), None);
        assert_eq!(position_bound_m(&r), Some(10.0));
        r.nucp_or_nic = Some(0);
        assert_eq!(position_bound_m(&r), None);
        r.mops_version = None;
        r.nucp_or_nic = None;
        let none = MinQuality {
            nacp: 0,
            nucp: 0,
            nic: 0,
            sil: 0,
        };
        assert_eq!(
            shortfall(&r, &none).map(|s| (s.indicator, s.value, s.minimum)),
            Some((Indicator::Nucp, 0, 1)),
            "no bound at all is never a reference"
        );
    }

    #[test]
    fn sil_is_read_from_the_first_extension() {
        for sil in 0..=3 {
            let r = AdsbReport {
                sil: Some(sil),
                ..sample()
            };
            let mut out = Vec::new();
            encode(&r, &mut out);
            let d = decode(&Record::parse(UAP, &out).unwrap()).unwrap();
            assert_eq!((d.sil, d.nacp), (Some(sil), Some(10)));
        }
    }
}
