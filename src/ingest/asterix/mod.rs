//! ASTERIX ingest: decoded CAT048 reports become plots, CAT021 reports reference
//! positions, CAT034 messages each radar's station status; [`render`] is the way back
//! (plots and references as CAT048 and CAT021), and [`listen`] holds the listeners (UDP
//! unicast, UDP multicast, TCP) that feed the service.
//!
//! Radars are found by SAC/SIC (`sac`, `sic` on `[[radar]]`). A plot's identity is its
//! Mode S address (six hex digits), else its Mode 3/A code (`A` + four octal digits).
//! Flight level becomes `altitude_m` through the standard atmosphere
//! ([`crate::asterix::flight_level_to_m`]). Times of day become absolute times by
//! [`crate::asterix::resolve_time_of_day`] against the receive clock.
//!
//! Over UDP nothing can push back: when the ingest queue is full the datagram's plots
//! are dropped and counted per radar (`udp_queue_full`). Over TCP the connection is
//! simply not read while the queue is full, as for NDJSON.

pub(crate) mod compare;
pub mod listen;
pub mod render;

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Mutex, PoisonError};

use crate::asterix::cat021::{self, AdsbReport, MinQuality};
use crate::asterix::cat034::{MessageType, ServiceMessage};
use crate::asterix::cat048::{self, TargetReport};
use crate::asterix::cat063::SensorStatus;
use crate::asterix::{self, DecodeError, Event, Message, address_id};
use crate::config::Config;
use crate::domain::params::BiasVector;
use crate::domain::{Detection, Height, Mode3A, Plot, RadarIdx, ReferencePoint};
use crate::geometry::{Frame, Geodetic, geodetic_to_ecef};
use crate::ingest::duplicates::Duplicates;
use crate::network::Routes;

/// A decoded record that was not used: for which radar (when known) and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Unused {
    pub(crate) radar: Option<RadarIdx>,
    pub(crate) reason: &'static str,
    /// The SAC/SIC of a source no radar is configured for.
    pub(crate) unmapped: Option<(u8, u8)>,
}

fn unused(radar: Option<RadarIdx>, reason: &'static str) -> Unused {
    Unused {
        radar,
        reason,
        unmapped: None,
    }
}

fn unmapped(sac: u8, sic: u8) -> Unused {
    Unused {
        unmapped: Some((sac, sic)),
        ..unused(None, "asterix_unknown_source")
    }
}

/// A radar's latest CAT034 status: what the station says about itself.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct StationStatus {
    /// Time of the latest service message, UNIX seconds.
    pub(crate) last_message_s: Option<f64>,
    pub(crate) north_markers: u64,
    pub(crate) rotation_period_s: Option<f64>,
    pub(crate) site: Option<asterix::cat034::SitePosition>,
    /// I034/090: the station's own range and azimuth error estimate.
    pub(crate) collimation_range_m: Option<f64>,
    pub(crate) collimation_azimuth_deg: Option<f64>,
    /// Other systems' CAT063 of this radar, the latest of each, by their SAC/SIC.
    pub(crate) reported: Vec<Reported>,
}

impl StationStatus {
    pub(crate) fn apply(&mut self, m: &ServiceMessage, time_s: Option<f64>) {
        if time_s.is_some() {
            self.last_message_s = time_s;
        }
        if m.message_type == MessageType::NorthMarker {
            self.north_markers += 1;
        }
        if m.rotation_period_s.is_some() {
            self.rotation_period_s = m.rotation_period_s;
        }
        if m.site.is_some() {
            self.site = m.site;
        }
        if let Some(c) = m.collimation {
            self.collimation_range_m = Some(c.range_error_nm * asterix::NM_M);
            self.collimation_azimuth_deg = Some(c.azimuth_error_deg);
        }
    }
}

/// What another system's latest CAT063 says of a radar.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Reported {
    /// Time of the message, UNIX seconds (I063/030 resolved on the receiving clock).
    pub(crate) time_s: Option<f64>,
    pub(crate) message: SensorStatus,
}

impl StationStatus {
    /// Keeps `message` as the latest from its sending system (I063/010).
    pub(crate) fn report(&mut self, message: &SensorStatus, time_s: Option<f64>) {
        let r = Reported {
            time_s,
            message: message.clone(),
        };
        match self
            .reported
            .iter_mut()
            .find(|x| x.message.system == message.system)
        {
            Some(x) => *x = r,
            None => {
                self.reported.push(r);
                self.reported.sort_by_key(|x| x.message.system);
            }
        }
    }
}

/// What re-emitting corrected CAT048 needs: the corrections in force and, on a live
/// feed, the plots forwarded before (a feed arriving twice is forwarded once).
#[derive(Clone, Copy)]
pub struct Reemit<'a> {
    pub(crate) biases: &'a [BiasVector],
    pub(crate) forwarded: Option<&'a Mutex<Duplicates>>,
}

impl<'a> Reemit<'a> {
    /// Every plot re-emitted, copies or not (a file, read once).
    pub fn all(biases: &'a [BiasVector]) -> Self {
        Reemit {
            biases,
            forwarded: None,
        }
    }

    /// Whether `plot` is to be forwarded: not a copy of one forwarded before (counted
    /// in `copies` when it is).
    fn first_time(&self, plot: &Plot, copies: &mut u64) -> bool {
        let Some(forwarded) = self.forwarded else {
            return true;
        };
        let copy = forwarded
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .plot(plot);
        *copies += u64::from(copy);
        !copy
    }
}

/// What one datagram (or TCP chunk) gave.
#[derive(Debug, Default)]
pub struct Decoded {
    pub plots: Vec<Plot>,
    pub(crate) references: Vec<ReferencePoint>,
    pub(crate) service: Vec<ServiceReport>,
    /// Other systems' CAT063 of configured radars.
    pub(crate) sensor_status: Vec<SensorReport>,
    /// The CAT048 blocks to re-emit: records of known radars, position corrected.
    pub corrected: Vec<u8>,
    /// Plots not re-emitted: copies of plots forwarded before.
    pub(crate) copies_not_forwarded: u64,
    pub unused: Vec<Unused>,
    pub(crate) errors: Vec<DecodeError>,
    pub(crate) records: RecordCounts,
    pub(crate) other_blocks: u64,
}

/// One CAT063 record of a known radar, with its resolved time.
#[derive(Debug)]
pub(crate) struct SensorReport {
    pub(crate) radar: RadarIdx,
    pub(crate) message: SensorStatus,
    pub(crate) time_s: Option<f64>,
}

/// One CAT034 message of a known radar, with its resolved time.
#[derive(Debug)]
pub(crate) struct ServiceReport {
    pub(crate) radar: RadarIdx,
    pub(crate) message: ServiceMessage,
    pub(crate) time_s: Option<f64>,
}

/// Records read, by category.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub(crate) struct RecordCounts {
    pub(crate) cat048: u64,
    pub(crate) cat034: u64,
    pub(crate) cat021: u64,
    /// Another system's sensor status messages: counted, not used.
    pub(crate) cat063: u64,
}

/// Turns decoded ASTERIX into plots and references for one configuration.
#[derive(Debug, Clone)]
pub struct Translator {
    by_source: HashMap<(u8, u8), RadarIdx>,
    routes: Routes,
    frame: Frame,
    origin: Option<crate::geometry::SiteGeometry>,
    min_quality: MinQuality,
    /// Per radar, the addresses its ASTERIX may come from (empty: any).
    sources: Vec<Vec<IpAddr>>,
    reference_sources: Vec<IpAddr>,
    cat063_sources: Vec<IpAddr>,
    /// The service resolves a time of day to the latest instant at most this far ahead
    /// of the receive clock; offline tools (whose clock is the capture's) to the nearest.
    max_time_ahead_s: Option<f64>,
}

/// Whether `source` may speak for something restricted to `allowed` (files have no source).
fn admitted(allowed: &[IpAddr], source: Option<IpAddr>) -> bool {
    allowed.is_empty() || source.is_none_or(|s| allowed.contains(&s.to_canonical()))
}

impl Translator {
    pub fn new(config: &Config) -> Translator {
        Translator {
            by_source: config
                .network
                .radars
                .iter()
                .enumerate()
                .filter_map(|(i, r)| r.sac_sic.map(|s| (s, RadarIdx(i))))
                .collect(),
            routes: Routes::of(&config.network),
            frame: config.network.frame,
            origin: config.origin.clone(),
            min_quality: MinQuality {
                nacp: config.asterix.min_nacp,
                nucp: config.asterix.min_nucp,
                nic: config.asterix.min_nic,
                sil: config.asterix.min_sil,
            },
            sources: config
                .network
                .radars
                .iter()
                .map(|r| r.sources.clone())
                .collect(),
            reference_sources: config.asterix.reference_sources.clone(),
            cat063_sources: config.asterix.cat063_sources.clone(),
            max_time_ahead_s: None,
        }
    }

    /// The service's translator: no time of day resolves ahead of the receive clock by
    /// more than `server.max_time_ahead_s`.
    pub(crate) fn for_service(config: &Config) -> Translator {
        Translator {
            max_time_ahead_s: Some(config.server.max_time_ahead_s),
            ..Translator::new(config)
        }
    }

    /// A time of day as a time against the clock `reference_s`. A time of day has no
    /// date: in the service a station whose clock runs ahead by more than the tolerance
    /// thus lands almost a day behind, where its plots leave the window at once
    /// (counted per radar as stale) instead of claiming the network's future; a
    /// recorded capture replayed later lands in the past, where it belongs.
    fn time(&self, tod: f64, reference_s: f64) -> f64 {
        match self.max_time_ahead_s {
            Some(max) => asterix::resolve_time_of_day_before(tod, reference_s + max),
            None => asterix::resolve_time_of_day(tod, reference_s),
        }
    }

    pub(crate) fn radar(&self, sac: u8, sic: u8) -> Option<RadarIdx> {
        self.by_source.get(&(sac, sic)).copied()
    }

    /// A CAT048 report as a plot; `reference_s` resolves its time of day.
    pub fn plot(&self, r: &TargetReport, reference_s: f64) -> Result<Plot, Unused> {
        let radar = self.radar(r.sac, r.sic).ok_or(unmapped(r.sac, r.sic))?;
        let no = |reason| unused(Some(radar), reason);
        if r.descriptor.is_some_and(|d| d.simulated || d.test_target) {
            return Err(no("asterix_test_target"));
        }
        let tod = r.time_of_day_s.ok_or(no("asterix_no_time"))?;
        let time_s = self.time(tod, reference_s);
        let (rho, theta) = r.rho_nm.zip(r.theta_deg).ok_or(no("asterix_no_position"))?;
        if rho <= 0.0 {
            return Err(no("asterix_zero_range"));
        }
        // A flight level is pressure altitude: its height is resolved at alignment.
        let pressure_altitude_m = r
            .flight_level
            .filter(|f| !f.garbled)
            .map(|f| asterix::flight_level_to_m(f.fl));
        if pressure_altitude_m.is_none() && self.frame == Frame::Wgs84 {
            return Err(no("asterix_no_altitude"));
        }
        // Only a Mode S address is an identity; a Mode 3/A code narrows association.
        let mode3a = r
            .mode3a
            .filter(|m| !m.garbled && !m.not_validated)
            .and_then(|m| Mode3A::new(m.code));
        let detection = r.descriptor.and_then(|d| Detection::from_cat048_typ(d.typ));
        Ok(Plot {
            radar: self.routes.route(radar, detection),
            time_s,
            range_m: rho * asterix::NM_M,
            azimuth_rad: theta.to_radians(),
            target: r.address.map(|a| address_id(a).into()),
            height: pressure_altitude_m.map(Height::Pressure),
            mode3a,
            track: r.track_number.map(u32::from),
            detection,
        })
    }

    /// A CAT021 report as a reference position, marked where its quality falls short.
    pub fn reference(&self, r: &AdsbReport, reference_s: f64) -> Result<ReferencePoint, Unused> {
        if r.simulated || r.test_target {
            return Err(unused(None, "asterix_test_target"));
        }
        let address = r.address.ok_or(unused(None, "asterix_no_address"))?;
        let tod = r.time_of_day_s.ok_or(unused(None, "asterix_no_time"))?;
        let time_s = self.time(tod, reference_s);
        let (lat, lon) = r
            .lat_deg
            .zip(r.lon_deg)
            .ok_or(unused(None, "asterix_no_position"))?;
        // A report below the configured quality is kept to name its aircraft, not used.
        let shortfall = cat021::shortfall(r, &self.min_quality);
        let bound_m = cat021::position_bound_m(r).unwrap_or(f64::INFINITY);
        let height_m = r
            .geometric_height_ft
            .or(r.flight_level.map(|fl| fl * 100.0))
            .map(|ft| ft * asterix::FT_M)
            .ok_or(unused(None, "asterix_no_height"))?;
        let g = Geodetic {
            lat_rad: lat.to_radians(),
            lon_rad: lon.to_radians(),
            height_m,
        };
        let position = match self.frame {
            Frame::Wgs84 => geodetic_to_ecef(g),
            Frame::Flat => {
                let origin = self
                    .origin
                    .as_ref()
                    .ok_or(unused(None, "asterix_no_origin"))?;
                let (x, y) = origin.to_tangent_plane(&geodetic_to_ecef(g));
                nalgebra::Vector3::new(x, y, 0.0)
            }
        };
        Ok(ReferencePoint {
            time_s,
            target: address_id(address).into(),
            position,
            // A 95% horizontal bound is 2.45 sigma of a circular normal.
            sigma_m: bound_m / 2.4477,
            baro_offset_m: r
                .geometric_height_ft
                .zip(r.flight_level)
                .map(|(geo_ft, fl)| (geo_ft - fl * 100.0) * asterix::FT_M),
            shortfall,
        })
    }

    /// Decodes a datagram from a trusted source (a file); with `reemit`, also builds the
    /// corrected CAT048 blocks.
    pub fn decode(
        &self,
        config: &Config,
        data: &[u8],
        reference_s: f64,
        reemit: Option<Reemit<'_>>,
    ) -> Decoded {
        self.decode_from(config, data, reference_s, reemit, None)
    }

    /// The same for a datagram from `source`: records for a radar (or references) whose
    /// configured sources do not include it are refused (`asterix_source_not_allowed`).
    pub(crate) fn decode_from(
        &self,
        config: &Config,
        data: &[u8],
        reference_s: f64,
        reemit: Option<Reemit<'_>>,
        source: Option<IpAddr>,
    ) -> Decoded {
        let mut out = Decoded::default();
        let mut pending: Option<(usize, Vec<u8>)> = None;
        let flush = |pending: &mut Option<(usize, Vec<u8>)>, corrected: &mut Vec<u8>| {
            if let Some((_, records)) = pending.take()
                && !records.is_empty()
            {
                asterix::write_block(cat048::CATEGORY, &records, corrected);
            }
        };
        asterix::decode(data, |event| match event {
            Event::Record {
                block,
                record,
                message,
            } => match message {
                Message::TargetReport(r) => {
                    out.records.cat048 += 1;
                    let plot = self.plot(&r, reference_s).and_then(|p| {
                        if admitted(&self.sources[p.radar.index()], source) {
                            Ok(p)
                        } else {
                            Err(unused(Some(p.radar), "asterix_source_not_allowed"))
                        }
                    });
                    match plot {
                        Ok(plot) => {
                            if let Some(r) = &reemit
                                && r.first_time(&plot, &mut out.copies_not_forwarded)
                            {
                                let biases = r.biases;
                                if pending.as_ref().is_some_and(|(b, _)| *b != block) {
                                    flush(&mut pending, &mut out.corrected);
                                }
                                let records = &mut pending.get_or_insert((block, Vec::new())).1;
                                corrected_record(
                                    config,
                                    &plot,
                                    &biases[plot.radar.index()],
                                    &record,
                                    records,
                                );
                            }
                            out.plots.push(plot);
                        }
                        Err(u) => out.unused.push(u),
                    }
                }
                Message::Service(m) => {
                    out.records.cat034 += 1;
                    match self.radar(m.sac, m.sic) {
                        Some(radar) if !admitted(&self.sources[radar.index()], source) => out
                            .unused
                            .push(unused(Some(radar), "asterix_source_not_allowed")),
                        Some(radar) => {
                            let t = m
                                .time_of_day_s
                                .map(|tod| asterix::resolve_time_of_day(tod, reference_s));
                            out.service.push(ServiceReport {
                                radar,
                                message: m,
                                time_s: t,
                            });
                        }
                        None => out.unused.push(unmapped(m.sac, m.sic)),
                    }
                }
                Message::SensorStatus(m) => {
                    out.records.cat063 += 1;
                    match self.radar(m.sensor.0, m.sensor.1) {
                        _ if !admitted(&self.cat063_sources, source) => {
                            out.unused.push(unused(None, "asterix_source_not_allowed"))
                        }
                        Some(radar) => {
                            let t = m
                                .time_of_day_s
                                .map(|tod| asterix::resolve_time_of_day(tod, reference_s));
                            out.sensor_status.push(SensorReport {
                                radar,
                                message: m,
                                time_s: t,
                            });
                        }
                        None => out.unused.push(unmapped(m.sensor.0, m.sensor.1)),
                    }
                }
                Message::Adsb(r) => {
                    out.records.cat021 += 1;
                    let reference = if admitted(&self.reference_sources, source) {
                        self.reference(&r, reference_s)
                    } else {
                        Err(unused(None, "asterix_source_not_allowed"))
                    };
                    match reference {
                        Ok(p) => out.references.push(p),
                        Err(u) => out.unused.push(u),
                    }
                }
            },
            Event::OtherCategory(_) => out.other_blocks += 1,
            Event::Error(e) => out.errors.push(e),
        });
        flush(&mut pending, &mut out.corrected);
        out
    }
}

/// Appends the record with its position replaced by the bias-corrected one. A plot
/// whose correction has no solution is re-emitted as received.
fn corrected_record(
    config: &Config,
    plot: &Plot,
    bias: &BiasVector,
    record: &asterix::Record,
    out: &mut Vec<u8>,
) {
    let start = out.len();
    out.extend_from_slice(record.bytes());
    if bias.iter().all(|b| *b == 0.0) {
        return;
    }
    let site = &config.network.radar(plot.radar).site;
    if let Some((range_m, azimuth_rad)) = site.correct(
        bias,
        plot.range_m,
        plot.azimuth_rad,
        plot.height
            .map_or(0.0, |h| h.resolve_m(&config.network.atmosphere)),
    ) {
        cat048::rewrite_position(
            &mut out[start..],
            record,
            range_m / asterix::NM_M,
            azimuth_rad.to_degrees(),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::asterix::Record;
    use crate::domain::{Indicator, Shortfall};

    fn config_toml() -> String {
        crate::config::fixture::network_toml(
            &[crate::config::fixture::TestRadar {
                id: "A",
                extra: "sac = 25\nsic = 201",
            }],
            "origin_lat_deg = 48.0\norigin_lon_deg = 2.0",
            "",
        )
    }

    fn config() -> Config {
        Config::from_toml(&config_toml()).unwrap()
    }

    fn sample_block() -> Vec<u8> {
        include_bytes!("../../../tests/data/asterix/cat048.raw").to_vec()
    }

    #[test]
    fn the_real_record_becomes_a_plot() {
        let config = config();
        let t = Translator::new(&config);
        let reference = 1_700_006_400.0 + 27_000.0;
        let d = t.decode(&config, &sample_block(), reference, None);
        assert_eq!(
            d.records,
            RecordCounts {
                cat048: 1,
                cat034: 0,
                cat021: 0,
                cat063: 0
            }
        );
        let p = &d.plots[0];
        assert_eq!(p.radar, RadarIdx(0));
        assert_eq!(p.time_s, 1_700_006_400.0 + 27354.6015625);
        assert_eq!(p.range_m, 197.68359375 * 1852.0);
        assert_eq!(p.target.as_deref(), Some("3C660C"));
        // A flight level is pressure altitude; the height is resolved at alignment.
        assert_eq!(p.height, Some(Height::Pressure(330.0 * 30.48)));
        assert_eq!(p.mode3a.map(|m| m.to_string()).as_deref(), Some("1000"));
        assert_eq!(p.track, Some(3563));
    }

    #[test]
    fn the_detection_type_routes_a_psr_only_report_to_the_primary_channel() {
        let toml = config_toml().replace(
            "sic = 201",
            "sic = 201\n[radar.psr]\nrange_sigma_m = 60.0\nazimuth_sigma_deg = 0.1",
        );
        let config = Config::from_toml(&toml).unwrap();
        let t = Translator::new(&config);
        let block = sample_block();
        let rec = Record::parse(cat048::UAP, &block[3..]).unwrap();
        let mut report = cat048::decode(&rec).unwrap();
        let mut entry = |typ: u8| {
            report.descriptor.as_mut().unwrap().typ = typ;
            let p = t.plot(&report, 1_700_006_400.0).unwrap();
            (p.radar, p.detection)
        };
        assert_eq!(entry(5), (RadarIdx(0), Some(Detection::Ssr)));
        assert_eq!(entry(7), (RadarIdx(0), Some(Detection::Combined)));
        assert_eq!(entry(1), (RadarIdx(1), Some(Detection::Psr)));
        assert_eq!(entry(0), (RadarIdx(0), None));
    }

    #[test]
    fn unknown_sources_and_broken_blocks_are_counted_not_fatal() {
        let config = Config::from_toml(&config_toml().replace("sic = 201", "sic = 7")).unwrap();
        let t = Translator::new(&config);
        let mut data = sample_block();
        // A broken block after a good one: the good one is still read.
        data.extend_from_slice(&[48, 0, 5, 0xFF, 0xFF]);
        let d = t.decode(&config, &data, 0.0, None);
        assert!(d.plots.is_empty());
        assert_eq!(d.unused.len(), 1);
        assert_eq!(d.unused[0].reason, "asterix_unknown_source");
        assert!(d.unused[0].unmapped.is_some());
        assert_eq!(d.errors.len(), 1);
    }

    #[test]
    fn corrections_rewrite_the_re_emitted_record() {
        let config = config();
        let t = Translator::new(&config);
        let mut bias = BiasVector::zeros();
        bias[crate::domain::params::Param::RangeOffset.slot()] = 926.0;
        let d = t.decode(&config, &sample_block(), 0.0, Some(Reemit::all(&[bias])));
        let again = t.decode(&config, &d.corrected, 0.0, None);
        assert_eq!(again.plots.len(), 1);
        let (raw, fixed) = (&d.plots[0], &again.plots[0]);
        assert!((raw.range_m - fixed.range_m - 926.0).abs() < 1852.0 / 256.0);
        assert_eq!(raw.target, fixed.target);
        // Found by the fuzzer: a correction that brings a plot to the antenna still
        // re-emits a plot (one RHO LSB out).
        let mut near = sample_block();
        near[12..14].copy_from_slice(&[0, 1]);
        let mut to_zero = BiasVector::zeros();
        to_zero[crate::domain::params::Param::RangeOffset.slot()] = 7.0;
        let d = t.decode(&config, &near, 0.0, Some(Reemit::all(&[to_zero])));
        assert_eq!(d.plots.len(), 1);
        assert_eq!(t.decode(&config, &d.corrected, 0.0, None).plots.len(), 1);
        let zero = t.decode(
            &config,
            &sample_block(),
            0.0,
            Some(Reemit::all(&[BiasVector::zeros()])),
        );
        assert_eq!(zero.corrected, sample_block());
    }

    #[test]
    fn adsb_references_respect_quality_and_project_to_the_plane() {
        let config = config();
        let t = Translator::new(&config);
        let good = AdsbReport {
            sac: 25,
            sic: 50,
            time_of_day_s: Some(100.0),
            lat_deg: Some(48.1),
            lon_deg: Some(2.0),
            address: Some(0xABCDEF),
            nucp_or_nic: Some(8),
            nacp: Some(9),
            sil: Some(3),
            mops_version: Some(2),
            geometric_height_ft: Some(30_000.0),
            ..AdsbReport::default()
        };
        let r = t.reference(&good, 86_400.0).unwrap();
        assert_eq!(r.target.as_ref(), "ABCDEF");
        assert_eq!(r.time_s, 86_500.0);
        assert!(r.position.x.abs() < 1.0, "{}", r.position);
        assert!((r.position.y - 11_120.0).abs() < 20.0, "{}", r.position);
        assert!((r.sigma_m - 30.0 / 2.4477).abs() < 1e-9);
        assert_eq!(r.shortfall, None);
        let poor = AdsbReport {
            nacp: Some(6),
            ..good.clone()
        };
        assert_eq!(
            t.reference(&poor, 0.0).unwrap().shortfall,
            Some(Shortfall {
                indicator: Indicator::Nacp,
                value: 6,
                minimum: 8
            }),
            "kept, to be named"
        );
    }

    #[test]
    fn sources_restrict_who_speaks_for_a_radar() {
        let config = Config::from_toml(
            &config_toml().replace("sic = 201", "sic = 201\nsources = [\"10.0.0.7\"]"),
        )
        .unwrap();
        let t = Translator::new(&config);
        let from = |ip: &str| {
            t.decode_from(
                &config,
                &sample_block(),
                0.0,
                None,
                Some(ip.parse().unwrap()),
            )
        };
        assert_eq!(from("10.0.0.7").plots.len(), 1);
        assert_eq!(from("::ffff:10.0.0.7").plots.len(), 1);
        let other = from("10.0.0.8");
        assert!(other.plots.is_empty());
        assert_eq!(
            other.unused,
            vec![unused(Some(RadarIdx(0)), "asterix_source_not_allowed")]
        );
        assert_eq!(t.decode(&config, &sample_block(), 0.0, None).plots.len(), 1);
    }

    #[test]
    fn cat063_of_a_known_radar_is_kept_from_its_sources_only() {
        let toml = config_toml() + "\n[asterix]\ncat063_sources = [\"10.0.0.9\"]\n";
        let config = Config::from_toml(&toml).unwrap();
        let t = Translator::new(&config);
        let status = |sensor, sic| SensorStatus {
            system: (7, sic),
            service: None,
            time_of_day_s: Some(100.0),
            sensor,
            connection: Some(asterix::cat063::Connection::Operational),
            time_bias_s: None,
            ssr_range: None,
            ssr_azimuth_bias_deg: Some(0.25),
            psr_range: None,
            psr_azimuth_bias_deg: None,
            psr_elevation_bias_deg: None,
        };
        let mut records = Vec::new();
        asterix::cat063::encode(&status((25, 201), 1), &mut records);
        asterix::cat063::encode(&status((25, 99), 1), &mut records);
        let mut block = Vec::new();
        asterix::write_block(asterix::cat063::CATEGORY, &records, &mut block);
        let from = |ip: &str| t.decode_from(&config, &block, 0.0, None, Some(ip.parse().unwrap()));
        let d = from("10.0.0.9");
        assert_eq!(d.records.cat063, 2);
        assert_eq!(d.sensor_status.len(), 1);
        assert_eq!(d.sensor_status[0].radar, RadarIdx(0));
        assert_eq!(d.unused, vec![unmapped(25, 99)]);
        let refused = from("10.0.0.8");
        assert!(refused.sensor_status.is_empty());
        assert_eq!(refused.unused.len(), 2);
        assert!(
            refused
                .unused
                .iter()
                .all(|u| u.reason == "asterix_source_not_allowed")
        );
        // The latest of each sending system is kept, by its SAC/SIC.
        let mut station = StationStatus::default();
        station.report(&status((25, 201), 2), Some(1.0));
        station.report(&status((25, 201), 1), Some(2.0));
        station.report(&status((25, 201), 2), Some(3.0));
        let kept: Vec<_> = station
            .reported
            .iter()
            .map(|r| (r.message.system, r.time_s))
            .collect();
        assert_eq!(kept, vec![((7, 1), Some(2.0)), ((7, 2), Some(3.0))]);
    }

    #[test]
    fn stream_framing_waits_for_whole_blocks() {
        let b = sample_block();
        let mut two = b.clone();
        two.extend_from_slice(&b[..10]);
        assert_eq!(listen::complete_blocks(&two), Ok(b.len()));
        assert!(listen::complete_blocks(&[48, 0, 1]).is_err());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(1000))]

        /// Mutated real traffic through the whole ingest path, with a correction to
        /// apply: no panic, and whatever is re-emitted decodes again.
        #[test]
        fn mutated_traffic_through_ingest_never_panics(
            index in 0usize..200,
            flips in proptest::collection::vec((proptest::prelude::any::<usize>(), proptest::prelude::any::<u8>()), 0..6),
        ) {
            let config = Config::from_toml(&config_toml().replace("sic = 201", "sic = 12")).unwrap();
            let t = Translator::new(&config);
            let capture = crate::asterix::pcap::read(include_bytes!("../../../tests/data/asterix/cat_034_048.pcap")).unwrap();
            let mut d = capture.datagrams[index % capture.datagrams.len()].payload.clone();
            for (at, v) in &flips {
                let i = at % d.len();
                d[i] ^= v;
            }
            let mut bias = BiasVector::zeros();
            bias[crate::domain::params::Param::AzimuthOffset.slot()] = 0.01;
            let out = t.decode(&config, &d, 1.7e9, Some(Reemit::all(&[bias])));
            let again = t.decode(&config, &out.corrected, 1.7e9, None);
            proptest::prop_assert_eq!(again.plots.len(), out.plots.len());
            proptest::prop_assert!(again.errors.is_empty());
        }
    }
}
