//! Plot and reference parsing. The fast path deserialises into a borrowed struct; only
//! when it fails is the line re-read as a generic value to name the offending field.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use nalgebra::Vector3;
use serde::Deserialize;

use crate::config::Config;
use crate::domain::{Detection, Height, Mode3A, Plot, RadarIdx, ReferencePoint};
use crate::geometry::{Frame, Geodetic, geodetic_to_ecef};
use crate::network::Routes;

/// Why one input object was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct InputError {
    /// The field at fault, when one is.
    pub(crate) field: Option<String>,
    pub(crate) message: String,
    /// Malformed JSON (as opposed to a well-formed but invalid object).
    pub(crate) syntax: bool,
    /// The plot's radar, when it was known.
    pub(crate) radar: Option<RadarIdx>,
}

impl InputError {
    /// A short label for counting refusals.
    pub(crate) fn reason(&self) -> &str {
        match (&self.field, self.syntax) {
            (Some(f), _) => f,
            (None, true) => "syntax",
            (None, false) => "not_an_object",
        }
    }

    fn field(field: &str, message: impl Into<String>) -> InputError {
        InputError {
            field: Some(field.to_string()),
            message: message.into(),
            syntax: false,
            radar: None,
        }
    }
}

#[derive(Deserialize)]
struct RawPlot<'a> {
    #[serde(borrow)]
    radar: Cow<'a, str>,
    time: f64,
    range_m: f64,
    azimuth_deg: f64,
    #[serde(borrow, default)]
    target: Option<Cow<'a, str>>,
    #[serde(default)]
    altitude_m: Option<f64>,
    #[serde(default)]
    pressure_altitude_m: Option<f64>,
    #[serde(borrow, default)]
    mode3a: Option<Cow<'a, str>>,
    #[serde(default)]
    track: Option<u32>,
    #[serde(borrow, default)]
    detection: Option<Cow<'a, str>>,
}

#[derive(Deserialize)]
struct RawReference<'a> {
    time: f64,
    #[serde(borrow)]
    target: Cow<'a, str>,
    x_m: Option<f64>,
    y_m: Option<f64>,
    lat_deg: Option<f64>,
    lon_deg: Option<f64>,
    alt_m: Option<f64>,
    /// The aircraft's pressure altitude at the same time (wgs84): with `alt_m`, what its
    /// radar flight levels are corrected by.
    pressure_altitude_m: Option<f64>,
    sigma_m: f64,
}

/// Parses plots and references against one configuration (radar ids, frame).
#[derive(Debug, Clone)]
pub struct Parser {
    /// The radars a plot may name (a primary channel is reached by `detection`).
    radars: HashMap<String, RadarIdx>,
    routes: Routes,
    frame: Frame,
    max_target_bytes: usize,
    /// How far ahead of the service's wall clock a time may be ([`Parser::plot_live`]).
    max_time_ahead_s: f64,
}

/// UNIX seconds now. Read once per batch, not per plot: a clock read costs about as much
/// as parsing a number.
pub fn wall_now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl Parser {
    pub fn new(config: &Config) -> Parser {
        Parser {
            radars: config
                .network
                .radars
                .iter()
                .enumerate()
                .filter(|(_, r)| r.psr_of.is_none())
                .map(|(i, r)| (r.id.clone(), RadarIdx(i)))
                .collect(),
            routes: Routes::of(&config.network),
            frame: config.network.frame,
            max_target_bytes: config.server.max_target_bytes,
            max_time_ahead_s: config.server.max_time_ahead_s,
        }
    }

    /// A plot arriving at the service, whose wall clock reads `now_s`: also refused when
    /// stamped further ahead of it than `server.max_time_ahead_s`. ([`Parser::plot`]
    /// takes times as they are, for recorded files.)
    pub fn plot_live(&self, text: &str, now_s: f64) -> Result<Plot, InputError> {
        let p = self.plot(text)?;
        self.check_time(p.time_s, now_s).map_err(|e| InputError {
            radar: Some(p.radar),
            ..e
        })?;
        Ok(p)
    }

    /// A reference position arriving at the service (as [`Parser::plot_live`]).
    pub(crate) fn reference_live(
        &self,
        text: &str,
        now_s: f64,
    ) -> Result<ReferencePoint, InputError> {
        let r = self.reference(text)?;
        self.check_time(r.time_s, now_s)?;
        Ok(r)
    }

    /// No station may stamp data ahead of the service's clock: one such plot would
    /// otherwise claim the future of everyone's data.
    fn check_time(&self, time_s: f64, now: f64) -> Result<(), InputError> {
        let max = self.max_time_ahead_s;
        if time_s > now + max {
            return Err(InputError::field(
                "time",
                format!(
                    "time {time_s} is {:.1} s ahead of the service clock (at most {max} s allowed, server.max_time_ahead_s; UNIX seconds expected)",
                    time_s - now
                ),
            ));
        }
        Ok(())
    }

    /// One plot from one JSON object.
    pub fn plot(&self, text: &str) -> Result<Plot, InputError> {
        match serde_json::from_str::<RawPlot>(text) {
            Ok(raw) => self.validate_plot(raw),
            Err(e) => Err(diagnose(text, e, PLOT_FIELDS)),
        }
    }

    /// One plot from an already-parsed JSON value (array bodies).
    pub fn plot_value(&self, v: &serde_json::Value) -> Result<Plot, InputError> {
        match RawPlot::deserialize(v) {
            Ok(raw) => self.validate_plot(raw),
            Err(e) => Err(diagnose_value(v, e.to_string(), PLOT_FIELDS)),
        }
    }

    fn validate_plot(&self, raw: RawPlot) -> Result<Plot, InputError> {
        let radar = *self
            .radars
            .get(raw.radar.as_ref())
            .ok_or_else(|| InputError::field("radar", format!("unknown radar {:?}", raw.radar)))?;
        if let Some(t) = &raw.target {
            self.check_target(t).map_err(|e| InputError {
                radar: Some(radar),
                ..e
            })?;
        }
        let detection = raw
            .detection
            .as_deref()
            .map(|d| match d {
                "psr" => Ok(Detection::Psr),
                "ssr" => Ok(Detection::Ssr),
                "combined" => Ok(Detection::Combined),
                other => Err(InputError {
                    radar: Some(radar),
                    ..InputError::field(
                        "detection",
                        format!("unknown detection {other:?} (expected psr, ssr or combined)"),
                    )
                }),
            })
            .transpose()?;
        let entry = self.routes.route(radar, detection);
        Self::check_plot(entry, raw, detection, self.frame).map_err(|e| InputError {
            radar: Some(radar),
            ..e
        })
    }

    /// An identity costs memory in the buffer and the track table: it is bounded.
    fn check_target(&self, target: &str) -> Result<(), InputError> {
        if target.len() > self.max_target_bytes {
            return Err(InputError::field(
                "target",
                format!("target longer than {} bytes", self.max_target_bytes),
            ));
        }
        Ok(())
    }

    fn check_plot(
        radar: RadarIdx,
        raw: RawPlot,
        detection: Option<Detection>,
        frame: Frame,
    ) -> Result<Plot, InputError> {
        finite("time", raw.time)?;
        finite("range_m", raw.range_m)?;
        if raw.range_m <= 0.0 || raw.range_m > MAX_RANGE_M {
            return Err(InputError::field(
                "range_m",
                format!("range_m must be > 0 and at most {MAX_RANGE_M}"),
            ));
        }
        finite("azimuth_deg", raw.azimuth_deg)?;
        if !(0.0..360.0).contains(&raw.azimuth_deg) {
            return Err(InputError::field(
                "azimuth_deg",
                "azimuth_deg must be in [0, 360)",
            ));
        }
        if let Some(a) = raw.altitude_m {
            bounded("altitude_m", a, HEIGHT_M)?;
        }
        if let Some(a) = raw.pressure_altitude_m {
            bounded("pressure_altitude_m", a, HEIGHT_M)?;
        }
        if frame == Frame::Wgs84 && raw.altitude_m.is_none() && raw.pressure_altitude_m.is_none() {
            return Err(InputError::field(
                "altitude_m",
                "altitude_m or pressure_altitude_m is required in the wgs84 frame",
            ));
        }
        if raw.target.as_deref() == Some("") {
            return Err(InputError::field("target", "target must not be empty"));
        }
        let mode3a = raw
            .mode3a
            .as_deref()
            .map(str::parse::<Mode3A>)
            .transpose()
            .map_err(|e| InputError::field("mode3a", e))?;
        Ok(Plot {
            radar,
            time_s: raw.time,
            range_m: raw.range_m,
            azimuth_rad: raw.azimuth_deg.to_radians(),
            target: raw.target.map(|t| t.into()),
            height: Height::from_fields(raw.altitude_m, raw.pressure_altitude_m),
            mode3a,
            track: raw.track,
            detection,
        })
    }

    /// One reference position from one JSON object.
    pub fn reference(&self, text: &str) -> Result<ReferencePoint, InputError> {
        match serde_json::from_str::<RawReference>(text) {
            Ok(raw) => self.validate_reference(raw),
            Err(e) => Err(diagnose(text, e, REFERENCE_FIELDS)),
        }
    }

    pub fn reference_value(&self, v: &serde_json::Value) -> Result<ReferencePoint, InputError> {
        match RawReference::deserialize(v) {
            Ok(raw) => self.validate_reference(raw),
            Err(e) => Err(diagnose_value(v, e.to_string(), REFERENCE_FIELDS)),
        }
    }

    fn validate_reference(&self, raw: RawReference) -> Result<ReferencePoint, InputError> {
        finite("time", raw.time)?;
        bounded("sigma_m", raw.sigma_m, REFERENCE_SIGMA_M)?;
        if raw.target.is_empty() {
            return Err(InputError::field("target", "target must not be empty"));
        }
        self.check_target(&raw.target)?;
        if let Some(p) = raw.pressure_altitude_m {
            bounded("pressure_altitude_m", p, HEIGHT_M)?;
        }
        let need = |name: &str, v: Option<f64>| {
            let v = v.ok_or_else(|| {
                InputError::field(name, format!("{name} is required in this frame"))
            })?;
            finite(name, v).map(|_| v)
        };
        let position = match self.frame {
            Frame::Flat => {
                let flat = -MAX_FLAT_POSITION_M..=MAX_FLAT_POSITION_M;
                let (x, y) = (need("x_m", raw.x_m)?, need("y_m", raw.y_m)?);
                bounded("x_m", x, flat.clone())?;
                bounded("y_m", y, flat)?;
                Vector3::new(x, y, 0.0)
            }
            Frame::Wgs84 => {
                let lat = need("lat_deg", raw.lat_deg)?;
                let lon = need("lon_deg", raw.lon_deg)?;
                let alt = need("alt_m", raw.alt_m)?;
                bounded("lat_deg", lat, -90.0..=90.0)?;
                bounded("lon_deg", lon, -180.0..=180.0)?;
                bounded("alt_m", alt, HEIGHT_M)?;
                geodetic_to_ecef(Geodetic {
                    lat_rad: lat.to_radians(),
                    lon_rad: lon.to_radians(),
                    height_m: alt,
                })
            }
        };
        Ok(ReferencePoint {
            time_s: raw.time,
            target: raw.target.into(),
            position,
            sigma_m: raw.sigma_m,
            baro_offset_m: match (raw.alt_m, raw.pressure_altitude_m) {
                (Some(h), Some(p)) if self.frame == Frame::Wgs84 => Some(h - p),
                _ => None,
            },
            // The sender states its sigma; JSON carries no quality indicators.
            shortfall: None,
        })
    }
}

const PLOT_FIELDS: &[(&str, FieldKind)] = &[
    ("radar", FieldKind::String),
    ("time", FieldKind::Number),
    ("range_m", FieldKind::Number),
    ("azimuth_deg", FieldKind::Number),
    ("target", FieldKind::OptString),
    ("altitude_m", FieldKind::OptNumber),
    ("pressure_altitude_m", FieldKind::OptNumber),
    ("mode3a", FieldKind::OptString),
    ("track", FieldKind::OptInteger),
    ("detection", FieldKind::OptString),
];

const REFERENCE_FIELDS: &[(&str, FieldKind)] = &[
    ("time", FieldKind::Number),
    ("target", FieldKind::String),
    ("sigma_m", FieldKind::Number),
    ("x_m", FieldKind::OptNumber),
    ("y_m", FieldKind::OptNumber),
    ("lat_deg", FieldKind::OptNumber),
    ("lon_deg", FieldKind::OptNumber),
    ("alt_m", FieldKind::OptNumber),
    ("pressure_altitude_m", FieldKind::OptNumber),
];

#[derive(Clone, Copy)]
enum FieldKind {
    String,
    Number,
    OptString,
    OptNumber,
    OptInteger,
}

/// Physical bounds at the door (docs/API.md "Bounds"): a value outside them is a broken
/// or hostile source, refused with a 422 naming the field, never carried into an estimate
/// (a reference with a sigma of 1e-300 m would outweigh every radar).
const MAX_RANGE_M: f64 = 2_000_000.0;
const HEIGHT_M: std::ops::RangeInclusive<f64> = -1_000.0..=100_000.0;
const REFERENCE_SIGMA_M: std::ops::RangeInclusive<f64> = 0.1..=10_000.0;
const MAX_FLAT_POSITION_M: f64 = 10_000_000.0;

/// `v` finite and within `bounds`, or an error naming the field and the bounds.
fn bounded(field: &str, v: f64, bounds: std::ops::RangeInclusive<f64>) -> Result<(), InputError> {
    finite(field, v)?;
    if bounds.contains(&v) {
        Ok(())
    } else {
        Err(InputError::field(
            field,
            format!("{field} must be in [{}, {}]", bounds.start(), bounds.end()),
        ))
    }
}

fn finite(field: &str, v: f64) -> Result<(), InputError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(InputError::field(
            field,
            format!("{field} must be a finite number"),
        ))
    }
}

/// Slow path: the fast parse failed; find out why, naming the field when there is one.
fn diagnose(text: &str, err: serde_json::Error, fields: &[(&str, FieldKind)]) -> InputError {
    match serde_json::from_str::<serde_json::Value>(text) {
        Ok(v) => diagnose_value(&v, err.to_string(), fields),
        Err(syntax) => InputError {
            field: None,
            message: format!(
                "malformed JSON at line {} column {}: {syntax}",
                syntax.line(),
                syntax.column()
            ),
            syntax: true,
            radar: None,
        },
    }
}

fn diagnose_value(
    v: &serde_json::Value,
    fallback: String,
    fields: &[(&str, FieldKind)],
) -> InputError {
    let Some(obj) = v.as_object() else {
        return InputError {
            field: None,
            message: "expected a JSON object".into(),
            syntax: false,
            radar: None,
        };
    };
    for (name, kind) in fields {
        let value = obj.get(*name);
        let ok = match (kind, value) {
            (FieldKind::String, Some(x)) => x.is_string(),
            (FieldKind::Number, Some(x)) => x.is_number(),
            (FieldKind::String | FieldKind::Number, None) => {
                return InputError::field(name, format!("missing field {name}"));
            }
            (_, None | Some(serde_json::Value::Null)) => true,
            (FieldKind::OptString, Some(x)) => x.is_string(),
            (FieldKind::OptNumber, Some(x)) => x.is_number(),
            (FieldKind::OptInteger, Some(x)) => x.as_u64().is_some_and(|n| n <= u32::MAX as u64),
        };
        if !ok {
            return InputError::field(name, format!("field {name} has the wrong type"));
        }
    }
    InputError {
        field: None,
        message: fallback,
        syntax: false,
        radar: None,
    }
}

/// A refused line of an input file.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}:{line}: {error}")]
    Line {
        path: String,
        line: usize,
        error: InputError,
    },
}

/// Bytes read at a time; the lines of each block are parsed on every core.
const NDJSON_BLOCK_BYTES: usize = 8 << 20;

/// Reads an NDJSON file (blank lines allowed), refusing it at the first bad line; `wrap`
/// sees the file first (a progress bar counting its bytes). The file is read in blocks
/// cut at a line's end, each block's lines parsed in parallel and kept in file order.
pub(crate) fn read_ndjson<T: Send>(
    path: &Path,
    parse: impl Fn(&str) -> Result<T, InputError> + Sync,
    wrap: impl FnOnce(std::fs::File) -> Box<dyn std::io::Read>,
) -> Result<Vec<T>, FileError> {
    let io = |source| FileError::Io {
        path: path.display().to_string(),
        source,
    };
    let reader = wrap(std::fs::File::open(path).map_err(io)?);
    read_blocks(path, reader, NDJSON_BLOCK_BYTES, parse)
}

fn read_blocks<T: Send>(
    path: &Path,
    mut reader: impl std::io::Read,
    block_bytes: usize,
    parse: impl Fn(&str) -> Result<T, InputError> + Sync,
) -> Result<Vec<T>, FileError> {
    use rayon::prelude::*;
    let name = || path.display().to_string();
    let io = |source| FileError::Io {
        path: name(),
        source,
    };
    let mut out = Vec::new();
    let mut block: Vec<u8> = Vec::with_capacity(block_bytes);
    let mut first_line = 1;
    loop {
        let start = block.len();
        block.resize(start + block_bytes, 0);
        let read = reader.read(&mut block[start..]).map_err(io)?;
        block.truncate(start + read);
        let done = read == 0;
        // The block ends at its last full line; the rest starts the next one.
        let cut = match (done, block.iter().rposition(|&b| b == b'\n')) {
            (true, _) => block.len(),
            (false, Some(newline)) => newline + 1,
            (false, None) => continue,
        };
        let rest = block.split_off(cut);
        let text = std::str::from_utf8(&block)
            .map_err(|e| io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?;
        let lines: Vec<&str> = text.lines().collect();
        let parsed: Vec<Option<Result<T, InputError>>> = lines
            .par_iter()
            .map(|line| (!line.trim().is_empty()).then(|| parse(line)))
            .collect();
        for (k, result) in parsed.into_iter().enumerate() {
            if let Some(result) = result {
                out.push(result.map_err(|error| FileError::Line {
                    path: name(),
                    line: first_line + k,
                    error,
                })?);
            }
        }
        first_line += lines.len();
        block = rest;
        if done {
            return Ok(out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn ndjson_blocks_cut_between_lines_keep_order_blanks_and_line_numbers() {
        let parse = |l: &str| {
            l.parse::<u32>()
                .map_err(|_| InputError::field("line", "not a number"))
        };
        let text = "1\n22\n\n333\r\n4444\n  \n55555\n6";
        for block_bytes in [1, 2, 3, 7, 64] {
            let read = read_blocks(Path::new("t"), text.as_bytes(), block_bytes, parse);
            assert_eq!(
                read.unwrap(),
                vec![1, 22, 333, 4444, 55555, 6],
                "{block_bytes}"
            );
            let bad = "1\n\nx\n4\ny\n";
            match read_blocks(Path::new("t"), bad.as_bytes(), block_bytes, parse) {
                Err(FileError::Line { line, .. }) => assert_eq!(line, 3, "{block_bytes}"),
                other => panic!("{other:?}"),
            }
        }
        assert!(
            read_blocks(Path::new("t"), &b""[..], 8, parse)
                .unwrap()
                .is_empty()
        );
    }

    fn parser() -> Parser {
        let c = Config::from_toml(&crate::config::fixture::network_toml(
            &crate::config::fixture::plain(&["A"]),
            "",
            "",
        ))
        .unwrap();
        Parser::new(&c)
    }

    #[test]
    fn a_psr_only_plot_goes_to_its_radars_primary_channel_where_one_is_configured() {
        use crate::config::fixture::{TestRadar, network_toml};
        let radars = [
            TestRadar {
                id: "A",
                extra: "[radar.psr]\nrange_sigma_m = 60.0\nazimuth_sigma_deg = 0.1",
            },
            TestRadar { id: "B", extra: "" },
        ];
        let c = Config::from_toml(&network_toml(&radars, "", "")).unwrap();
        assert_eq!(c.network.radars[2].id, "A/psr");
        let p = Parser::new(&c);
        let plot = |radar: &str, detection: &str| {
            p.plot(&format!(
                r#"{{"radar":"{radar}","time":1,"range_m":5,"azimuth_deg":3{detection}}}"#
            ))
        };
        let entry = |radar: &str, detection: &str| plot(radar, detection).unwrap().radar;
        assert_eq!(entry("A", r#","detection":"psr""#), RadarIdx(2));
        for other in ["", r#","detection":"ssr""#, r#","detection":"combined""#] {
            assert_eq!(entry("A", other), RadarIdx(0), "{other}");
        }
        // A radar without a channel keeps its PSR plots, marked.
        let b = plot("B", r#","detection":"psr""#).unwrap();
        assert_eq!((b.radar, b.detection), (RadarIdx(1), Some(Detection::Psr)));
        // The channel is reached by detection only, and an unknown type names the field.
        let e = plot("A/psr", "").unwrap_err();
        assert_eq!(e.field.as_deref(), Some("radar"));
        let e = plot("A", r#","detection":"mlat""#).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("detection"), "{e:?}");
        // Written back, a channel's plot is its radar's with its detection.
        let line = b.to_json(&c.network);
        let back = p.plot(
            &plot("A", r#","detection":"psr""#)
                .unwrap()
                .to_json(&c.network),
        );
        assert_eq!(back.unwrap().radar, RadarIdx(2));
        assert!(line.contains(r#""detection":"psr""#), "{line}");
    }

    #[test]
    fn the_service_refuses_times_ahead_of_its_clock() {
        let p = parser();
        let now = 1_800_000_000.0;
        let at = |t: f64| format!(r#"{{"radar":"A","time":{t},"range_m":5,"azimuth_deg":3}}"#);
        assert!(p.plot_live(&at(now + 9.0), now).is_ok());
        for t in [now + 7200.0, now * 1000.0] {
            let e = p.plot_live(&at(t), now).unwrap_err();
            assert_eq!(
                (e.field.as_deref(), e.radar),
                (Some("time"), Some(RadarIdx(0)))
            );
        }
        // Recorded files are taken as they are.
        assert!(p.plot(&at(now + 7200.0)).is_ok());
        let r = r#"{"time":1800007200,"target":"x","x_m":1,"y_m":2,"sigma_m":10}"#;
        assert_eq!(
            p.reference_live(r, now).unwrap_err().field.as_deref(),
            Some("time")
        );
    }

    #[test]
    fn parses_the_documented_plot() {
        let p = parser()
            .plot(r#"{"radar":"A","time":1700000012.5,"range_m":123456.7,"azimuth_deg":45.123,"target":"a0001f","altitude_m":10500.0,"track":17,"extra":[1]}"#)
            .unwrap();
        assert_eq!(p.radar, RadarIdx(0));
        assert_eq!(p.track, Some(17));
        assert_eq!(p.target.as_deref(), Some("a0001f"));
        assert!((p.azimuth_rad - 45.123f64.to_radians()).abs() < 1e-15);
    }

    #[test]
    fn names_the_field_at_fault() {
        let p = parser();
        let field = |s: &str| p.plot(s).unwrap_err().field;
        let f = |s: &str| Some(s.to_string());
        assert_eq!(
            field(r#"{"radar":"A","time":1,"range_m":5}"#),
            f("azimuth_deg")
        );
        assert_eq!(
            field(r#"{"radar":"A","time":1,"range_m":5,"azimuth_deg":360}"#),
            f("azimuth_deg")
        );
        assert_eq!(
            field(r#"{"radar":"A","time":1,"range_m":0,"azimuth_deg":3}"#),
            f("range_m")
        );
        assert_eq!(
            field(r#"{"radar":"A","time":"x","range_m":5,"azimuth_deg":3}"#),
            f("time")
        );
        assert_eq!(
            field(r#"{"radar":"Q","time":1,"range_m":5,"azimuth_deg":3}"#),
            f("radar")
        );
        assert!(
            p.plot(r#"{"radar":"A","time":1,"range_m":1e999,"azimuth_deg":3}"#)
                .is_err()
        );
        let e = p.plot(r#"{"radar":"A", "time"#).unwrap_err();
        assert!(e.syntax && e.message.contains("line 1"), "{e}");
        assert_eq!(p.plot("[1,2]").unwrap_err().field, None);
    }

    proptest! {
        #[test]
        fn never_panics_on_arbitrary_text(s in ".{0,200}") {
            let _ = parser().plot(&s);
            let _ = parser().reference(&s);
        }

        #[test]
        fn valid_plots_round_trip(t in 0.0f64..2e9, r in 1.0f64..5e5, a in 0.0f64..360.0) {
            let line = format!(r#"{{"radar":"A","time":{t},"range_m":{r},"azimuth_deg":{a}}}"#);
            let p = parser().plot(&line).unwrap();
            prop_assert_eq!(p.time_s, t);
            prop_assert_eq!(p.range_m, r);
        }
    }

    #[test]
    fn physically_impossible_values_are_refused_naming_the_field() {
        let p = parser();
        let refused = |text: &str, field: &str| {
            let e = if text.contains("radar") {
                p.plot(text).err()
            } else {
                p.reference(text).err()
            }
            .expect("refused");
            assert_eq!(e.field.as_deref(), Some(field), "{text}: {}", e.message);
        };
        refused(
            r#"{"radar":"A","time":1,"range_m":1e300,"azimuth_deg":3}"#,
            "range_m",
        );
        refused(
            r#"{"radar":"A","time":1,"range_m":5,"azimuth_deg":3,"altitude_m":1e300}"#,
            "altitude_m",
        );
        refused(
            r#"{"time":1,"target":"x","x_m":1,"y_m":2,"sigma_m":1e-300}"#,
            "sigma_m",
        );
        refused(
            r#"{"time":1,"target":"x","x_m":1e300,"y_m":2,"sigma_m":10}"#,
            "x_m",
        );
        // Within the bounds: taken.
        assert!(
            p.plot(r#"{"radar":"A","time":1,"range_m":450000,"azimuth_deg":3}"#)
                .is_ok()
        );
        assert!(
            p.reference(r#"{"time":1,"target":"x","x_m":1,"y_m":2,"sigma_m":0.5}"#)
                .is_ok()
        );
    }
}
