//! CAT063, sensor status messages (edition 1.6): what an SDPS says of each sensor it
//! uses, among it the sensor's biases. Encoded and decoded: I063/010 (the sending
//! system), /015 service, /030 time of message, /050 the sensor, /060 its connection
//! status (first octet), /070 time-stamping bias, /080 SSR/Mode S range gain and bias,
//! /081 SSR/Mode S azimuth bias, /090 PSR range gain and bias, /091 PSR azimuth bias,
//! /092 PSR elevation bias. RE and SP are sized and skipped.
//!
//! Signs: the standard corrects `range = (measured - bias) / (1 + gain)` and
//! `azimuth = measured - bias`, which is gridlock's "measured = true + bias" read
//! backwards, so values go across unchanged (metres to NM, radians nowhere here).

use serde_json::{Value, json};

use super::{DecodeError, Format, NM_M, Record, Uap, be_int, be_uint, put_int, write_fspec};

pub(crate) const CATEGORY: u8 = 63;

pub(crate) const UAP: Uap = &[
    Some(("I063/010", Format::Fixed(2))),
    Some(("I063/015", Format::Fixed(1))),
    Some(("I063/030", Format::Fixed(3))),
    Some(("I063/050", Format::Fixed(2))),
    Some(("I063/060", Format::Extended(1))),
    Some(("I063/070", Format::Fixed(2))),
    Some(("I063/080", Format::Fixed(4))),
    Some(("I063/081", Format::Fixed(2))),
    Some(("I063/090", Format::Fixed(4))),
    Some(("I063/091", Format::Fixed(2))),
    Some(("I063/092", Format::Fixed(2))),
    None,
    Some(("I063/RE", Format::Explicit)),
    Some(("I063/SP", Format::Explicit)),
];

/// I063/070: 1 ms.
pub(crate) const TIME_BIAS_LSB_S: f64 = 1e-3;
/// I063/080 and /090, the gain: 10^-5.
pub(crate) const GAIN_LSB: f64 = 1e-5;
/// I063/080 and /090, the bias: 1/128 NM.
pub(crate) const RANGE_BIAS_LSB_M: f64 = NM_M / 128.0;
/// I063/081, /091, /092: 360/2^16 degrees.
pub(crate) const ANGLE_LSB_DEG: f64 = 360.0 / 65_536.0;

/// I063/060 CON: the sensor's state as the sending system sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Connection {
    Operational,
    Degraded,
    Initialization,
    NotConnected,
}

impl Connection {
    fn code(self) -> u8 {
        match self {
            Connection::Operational => 0,
            Connection::Degraded => 1,
            Connection::Initialization => 2,
            Connection::NotConnected => 3,
        }
    }

    fn from_code(c: u8) -> Connection {
        match c & 3 {
            0 => Connection::Operational,
            1 => Connection::Degraded,
            2 => Connection::Initialization,
            _ => Connection::NotConnected,
        }
    }

    pub(crate) fn as_str(self) -> &'static str {
        match self {
            Connection::Operational => "operational",
            Connection::Degraded => "degraded",
            Connection::Initialization => "initialization",
            Connection::NotConnected => "not_connected",
        }
    }
}

/// A range gain and bias (I063/080 SSR, I063/090 PSR).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RangeBias {
    pub(crate) gain: f64,
    pub(crate) bias_m: f64,
}

/// One sensor's status message. A bias that is `None` is left out of the record.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorStatus {
    /// The sending system (I063/010).
    pub(crate) system: (u8, u8),
    pub(crate) service: Option<u8>,
    pub(crate) time_of_day_s: Option<f64>,
    /// The sensor (I063/050).
    pub(crate) sensor: (u8, u8),
    pub(crate) connection: Option<Connection>,
    pub(crate) time_bias_s: Option<f64>,
    pub(crate) ssr_range: Option<RangeBias>,
    pub(crate) ssr_azimuth_bias_deg: Option<f64>,
    pub(crate) psr_range: Option<RangeBias>,
    pub(crate) psr_azimuth_bias_deg: Option<f64>,
    pub(crate) psr_elevation_bias_deg: Option<f64>,
}

/// `value` in LSBs as a signed 16-bit field, or `None` where it does not fit: a value
/// clamped to the field's end would be sent as a bias the sensor does not have.
pub(crate) fn fit_i16(value: f64, lsb: f64) -> Option<i64> {
    let q = (value / lsb).round();
    (q.is_finite() && (-32_768.0..=32_767.0).contains(&q)).then_some(q as i64)
}

impl SensorStatus {
    /// Whether every bias it carries fits its item (a record never clamps).
    pub(crate) fn fits(&self) -> bool {
        let range = |r: &Option<RangeBias>| {
            r.is_none_or(|r| {
                fit_i16(r.gain, GAIN_LSB).is_some() && fit_i16(r.bias_m, RANGE_BIAS_LSB_M).is_some()
            })
        };
        let angle = |a: Option<f64>| a.is_none_or(|a| fit_i16(a, ANGLE_LSB_DEG).is_some());
        range(&self.ssr_range)
            && range(&self.psr_range)
            && self
                .time_bias_s
                .is_none_or(|t| fit_i16(t, TIME_BIAS_LSB_S).is_some())
            && angle(self.ssr_azimuth_bias_deg)
            && angle(self.psr_azimuth_bias_deg)
            && angle(self.psr_elevation_bias_deg)
    }
}

/// The record being written: its FRNs and its items' octets.
struct Items<'a> {
    frns: &'a mut Vec<usize>,
    body: &'a mut Vec<u8>,
}

impl Items<'_> {
    /// A signed 16-bit item, when there is a value and it fits.
    fn angle_or_time(&mut self, frn: usize, value: Option<f64>, lsb: f64) {
        if let Some(q) = value.and_then(|v| fit_i16(v, lsb)) {
            self.frns.push(frn);
            put_int(self.body, q, 2);
        }
    }

    /// A gain and bias item, when there is one and both fit.
    fn range(&mut self, frn: usize, r: Option<RangeBias>) {
        let fitted =
            r.and_then(|r| fit_i16(r.gain, GAIN_LSB).zip(fit_i16(r.bias_m, RANGE_BIAS_LSB_M)));
        if let Some((gain, bias)) = fitted {
            self.frns.push(frn);
            put_int(self.body, gain, 2);
            put_int(self.body, bias, 2);
        }
    }
}

/// Encodes one record; a bias that does not fit its item is left out.
pub(crate) fn encode(s: &SensorStatus, out: &mut Vec<u8>) {
    let mut frns = vec![1];
    let mut body = vec![s.system.0, s.system.1];
    if let Some(service) = s.service {
        frns.push(2);
        body.push(service);
    }
    if let Some(t) = s.time_of_day_s {
        frns.push(3);
        put_int(
            &mut body,
            ((t * 128.0).round() as i64).rem_euclid(128 * 86_400),
            3,
        );
    }
    frns.push(4);
    body.extend_from_slice(&[s.sensor.0, s.sensor.1]);
    if let Some(c) = s.connection {
        frns.push(5);
        // CON; PSR, SSR, MDS, ADS and MLT GO (their meaning is the monosensor's); no FX.
        body.push(c.code() << 6);
    }
    let mut items = Items {
        frns: &mut frns,
        body: &mut body,
    };
    items.angle_or_time(6, s.time_bias_s, TIME_BIAS_LSB_S);
    items.range(7, s.ssr_range);
    items.angle_or_time(8, s.ssr_azimuth_bias_deg, ANGLE_LSB_DEG);
    items.range(9, s.psr_range);
    items.angle_or_time(10, s.psr_azimuth_bias_deg, ANGLE_LSB_DEG);
    items.angle_or_time(11, s.psr_elevation_bias_deg, ANGLE_LSB_DEG);
    write_fspec(out, &frns);
    out.extend_from_slice(&body);
}

pub fn decode(rec: &Record) -> Result<SensorStatus, DecodeError> {
    let i010 = rec
        .item(1)
        .ok_or(DecodeError::Missing { item: "I063/010" })?;
    let i050 = rec
        .item(4)
        .ok_or(DecodeError::Missing { item: "I063/050" })?;
    let signed = |frn: usize, lsb: f64| rec.item(frn).map(|b| be_int(b, 16) as f64 * lsb);
    let range = |frn: usize| {
        rec.item(frn).map(|b| RangeBias {
            gain: be_int(&b[..2], 16) as f64 * GAIN_LSB,
            bias_m: be_int(&b[2..], 16) as f64 * RANGE_BIAS_LSB_M,
        })
    };
    Ok(SensorStatus {
        system: (i010[0], i010[1]),
        service: rec.item(2).map(|b| b[0]),
        time_of_day_s: rec.item(3).map(|b| be_uint(b) as f64 / 128.0),
        sensor: (i050[0], i050[1]),
        connection: rec.item(5).map(|b| Connection::from_code(b[0] >> 6)),
        time_bias_s: signed(6, TIME_BIAS_LSB_S),
        ssr_range: range(7),
        ssr_azimuth_bias_deg: signed(8, ANGLE_LSB_DEG),
        psr_range: range(9),
        psr_azimuth_bias_deg: signed(10, ANGLE_LSB_DEG),
        psr_elevation_bias_deg: signed(11, ANGLE_LSB_DEG),
    })
}

impl SensorStatus {
    /// The message as JSON, items keyed like the specification, in its units (NM, deg,
    /// ms), with gridlock's names beside them in metres and seconds.
    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        m.insert("category".into(), json!(CATEGORY));
        m.insert(
            "I010".into(),
            json!({"SAC": self.system.0, "SIC": self.system.1}),
        );
        if let Some(s) = self.service {
            m.insert("I015".into(), json!({"SID": s}));
        }
        if let Some(t) = self.time_of_day_s {
            m.insert("I030".into(), json!({"TOD": t}));
        }
        m.insert(
            "I050".into(),
            json!({"SAC": self.sensor.0, "SIC": self.sensor.1}),
        );
        if let Some(c) = self.connection {
            m.insert(
                "I060".into(),
                json!({"CON": c.code(), "status": c.as_str()}),
            );
        }
        if let Some(t) = self.time_bias_s {
            m.insert("I070".into(), json!({"TSB": t * 1e3, "time_offset_s": t}));
        }
        let range = |r: RangeBias, g: &str, b: &str| json!({g: r.gain, b: r.bias_m / NM_M, "range_offset_m": r.bias_m});
        if let Some(r) = self.ssr_range {
            m.insert("I080".into(), range(r, "SRG", "SRB"));
        }
        if let Some(a) = self.ssr_azimuth_bias_deg {
            m.insert("I081".into(), json!({"SAB": a}));
        }
        if let Some(r) = self.psr_range {
            m.insert("I090".into(), range(r, "PRG", "PRB"));
        }
        if let Some(a) = self.psr_azimuth_bias_deg {
            m.insert("I091".into(), json!({"PAB": a}));
        }
        if let Some(e) = self.psr_elevation_bias_deg {
            m.insert("I092".into(), json!({"PEB": e}));
        }
        Value::Object(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> SensorStatus {
        SensorStatus {
            system: (25, 100),
            service: Some(7),
            time_of_day_s: Some(43_200.5),
            sensor: (25, 201),
            connection: Some(Connection::Degraded),
            time_bias_s: Some(-0.125),
            ssr_range: Some(RangeBias {
                gain: 2.5e-4,
                bias_m: 250.0,
            }),
            ssr_azimuth_bias_deg: Some(-0.08),
            psr_range: None,
            psr_azimuth_bias_deg: None,
            psr_elevation_bias_deg: Some(0.5),
        }
    }

    #[test]
    fn a_record_reads_back_within_one_lsb_and_leaves_out_what_it_lacks() {
        let s = sample();
        let mut out = Vec::new();
        encode(&s, &mut out);
        let rec = Record::parse(UAP, &out).unwrap();
        assert_eq!(rec.len, out.len());
        assert!(rec.item(9).is_none() && rec.item(10).is_none());
        let d = decode(&rec).unwrap();
        assert_eq!(
            (d.system, d.sensor, d.service),
            ((25, 100), (25, 201), Some(7))
        );
        assert_eq!(d.connection, Some(Connection::Degraded));
        assert_eq!(d.time_of_day_s, Some(43_200.5));
        let close = |a: f64, b: f64, lsb: f64| assert!((a - b).abs() <= lsb / 2.0, "{a} {b}");
        close(d.time_bias_s.unwrap(), -0.125, TIME_BIAS_LSB_S);
        let r = d.ssr_range.unwrap();
        close(r.gain, 2.5e-4, GAIN_LSB);
        close(r.bias_m, 250.0, RANGE_BIAS_LSB_M);
        close(d.ssr_azimuth_bias_deg.unwrap(), -0.08, ANGLE_LSB_DEG);
        close(d.psr_elevation_bias_deg.unwrap(), 0.5, ANGLE_LSB_DEG);
        assert_eq!((d.psr_range, d.psr_azimuth_bias_deg), (None, None));
    }

    #[test]
    fn the_encoding_is_the_standards_octets() {
        let s = SensorStatus {
            system: (1, 2),
            service: None,
            time_of_day_s: None,
            sensor: (3, 4),
            connection: Some(Connection::Operational),
            time_bias_s: None,
            ssr_range: Some(RangeBias {
                gain: 1e-5,
                bias_m: -NM_M,
            }),
            ssr_azimuth_bias_deg: Some(ANGLE_LSB_DEG),
            psr_range: None,
            psr_azimuth_bias_deg: None,
            psr_elevation_bias_deg: None,
        };
        let mut out = Vec::new();
        encode(&s, &mut out);
        // FSPEC: FRN 1, 4, 5, 7 and FX; FRN 8. Then 010, 050, 060, 080 (gain 1, bias
        // -128 in 1/128 NM), 081 (one LSB).
        assert_eq!(
            out,
            [
                0b1001_1011,
                0b1000_0000,
                1,
                2,
                3,
                4,
                0,
                0x00,
                0x01,
                0xFF,
                0x80,
                0x00,
                0x01
            ]
        );
    }

    #[test]
    fn a_bias_beyond_its_item_is_left_out_not_clamped() {
        let mut s = sample();
        s.time_bias_s = Some(40.0);
        s.ssr_azimuth_bias_deg = Some(200.0);
        assert!(!s.fits());
        let mut out = Vec::new();
        encode(&s, &mut out);
        let d = decode(&Record::parse(UAP, &out).unwrap()).unwrap();
        assert_eq!((d.time_bias_s, d.ssr_azimuth_bias_deg), (None, None));
        assert!(d.ssr_range.is_some());
    }
}
