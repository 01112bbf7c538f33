//! Tracks: live bias-corrected tracks, one per target, each a constant-velocity Kalman
//! filter in a local east/north plane fed by every radar's corrected plots with that
//! radar's noise; tracks age out on data time. Also the quality figure: how far apart the
//! radars' time-aligned pictures of the same target are, raw and corrected.

use std::collections::HashMap;
use std::time::Instant;

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector3, Vector4};
use serde::Serialize;

use crate::alignment::{Observations, align};
use crate::config::Config;
use crate::domain::Plot;
use crate::domain::params::BiasVector;
use crate::domain::{RadarIdx, percentile};
use crate::geometry::{Frame, east_north_projection, ecef_to_geodetic, enu_basis};

/// White-acceleration process noise, (m/s²)².
const ACCEL_VARIANCE: f64 = 4.0;
/// A plot older than the track by more than this is not used for it.
const MAX_LATENESS_S: f64 = 2.0;

/// One radar's latest view of a target.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub(crate) struct RadarView {
    pub(crate) radar: String,
    pub(crate) time: f64,
    pub(crate) raw: Position,
    pub(crate) corrected: Position,
}

/// A position at the edge: x/y in the flat frame, lat/lon/alt in wgs84.
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub(crate) struct Position {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) x_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) y_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) lat_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) lon_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) alt_m: Option<f64>,
}

impl Position {
    pub(crate) fn flat(x_m: f64, y_m: f64) -> Position {
        Position {
            x_m: Some(x_m),
            y_m: Some(y_m),
            lat_deg: None,
            lon_deg: None,
            alt_m: None,
        }
    }

    pub(crate) fn geodetic(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Position {
        Position {
            x_m: None,
            y_m: None,
            lat_deg: Some(lat_deg),
            lon_deg: Some(lon_deg),
            alt_m: Some(alt_m),
        }
    }

    fn from_common(frame: Frame, p: &Vector3<f64>) -> Position {
        match frame {
            Frame::Flat => Position::flat(p.x, p.y),
            Frame::Wgs84 => {
                let g = ecef_to_geodetic(p);
                Position::geodetic(g.lat_rad.to_degrees(), g.lon_rad.to_degrees(), g.height_m)
            }
        }
    }
}

/// A track as served.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub(crate) struct TrackView {
    pub(crate) target: String,
    pub(crate) time: f64,
    #[serde(flatten)]
    pub(crate) position: Position,
    pub(crate) vx_mps: f64,
    pub(crate) vy_mps: f64,
    /// √(trace of the position covariance)/√2: the RMS of one horizontal axis.
    pub(crate) position_sigma_m: f64,
    pub(crate) radars: Vec<String>,
    pub(crate) updates: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) detail: Option<Vec<RadarView>>,
}

struct Track {
    /// Tangent-plane origin (common frame) and its east/north projection.
    origin: Vector3<f64>,
    projection: nalgebra::Matrix2x3<f64>,
    time: f64,
    x: Vector4<f64>,
    p: Matrix4<f64>,
    altitude_m: f64,
    /// The latest height a plot reported (flat-frame plots may carry none).
    reported_altitude_m: Option<f64>,
    updates: u64,
    /// Each contributing radar's latest plot.
    views: Vec<(RadarIdx, LastPlot)>,
    /// The radar whose plot started the track (it counts against that radar's cap).
    creator: RadarIdx,
    /// When its last plot arrived (wall clock): a track whose data stopped coming ages
    /// out even while the network's data time stands still.
    received: Instant,
}

/// A radar's view of a track counts (in `radars` and the detail) while its last plot is
/// at most this much older than the track: a few scans.
pub(crate) const VIEW_SPAN_S: f64 = 30.0;

/// A radar's latest plot of a track and the correction it was given.
#[derive(Debug, Clone, Copy)]
struct LastPlot {
    time_s: f64,
    range_m: f64,
    azimuth_rad: f64,
    altitude_m: f64,
    bias: BiasVector,
}

impl Track {
    fn new(
        frame: Frame,
        at: &Vector3<f64>,
        time: f64,
        r: &Matrix2<f64>,
        creator: RadarIdx,
        received: Instant,
    ) -> Track {
        let projection = east_north_projection(frame, at);
        let mut p = Matrix4::zeros();
        p.fixed_view_mut::<2, 2>(0, 0).copy_from(r);
        p[(2, 2)] = 300.0f64.powi(2);
        p[(3, 3)] = 300.0f64.powi(2);
        Track {
            origin: *at,
            projection,
            time,
            x: Vector4::zeros(),
            p,
            altitude_m: 0.0,
            reported_altitude_m: None,
            updates: 1,
            views: Vec::new(),
            creator,
            received,
        }
    }

    fn predict(&mut self, dt: f64) {
        let f = Matrix4::new(
            1.0, 0.0, dt, 0.0, //
            0.0, 1.0, 0.0, dt, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        );
        let (dt2, dt3, dt4) = (dt * dt, dt * dt * dt / 2.0, dt.powi(4) / 4.0);
        let q = Matrix4::new(
            dt4, 0.0, dt3, 0.0, //
            0.0, dt4, 0.0, dt3, //
            dt3, 0.0, dt2, 0.0, //
            0.0, dt3, 0.0, dt2,
        ) * ACCEL_VARIANCE;
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + q;
    }

    fn update(&mut self, z: Vector2<f64>, r: &Matrix2<f64>) {
        let h = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let s = h * self.p * h.transpose() + r;
        let Some(s_inv) = s.try_inverse() else { return };
        let k = self.p * h.transpose() * s_inv;
        self.x += k * (z - h * self.x);
        self.p = (Matrix4::identity() - k * h) * self.p;
        self.updates += 1;
    }
}

/// What became of a plot fed to the tracks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Fed {
    /// A track was started or updated.
    Tracked,
    /// No track could take it (no identity, no position, too late).
    Untracked,
    /// It would have started a track, but the table (or its radar's share) is full.
    TableFull,
}

/// Every live track, keyed by target, within `server.max_tracks` in all and
/// `server.max_tracks_per_radar` started by any one radar: past a cap a new target gets
/// no track (counted) until tracks age out, so no station can crowd out the others.
pub(crate) struct TrackTable {
    frame: Frame,
    timeout_s: f64,
    max_tracks: usize,
    max_per_radar: usize,
    tracks: HashMap<Box<str>, Track>,
    /// Live tracks started by each radar, by radar index.
    started_by: Vec<usize>,
}

impl TrackTable {
    pub fn new(config: &Config) -> TrackTable {
        TrackTable {
            frame: config.network.frame,
            timeout_s: config.server.track_timeout_s,
            max_tracks: config.server.max_tracks,
            max_per_radar: config.server.max_tracks_per_radar,
            tracks: HashMap::new(),
            started_by: Vec::new(),
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.tracks.len()
    }

    /// The track a plot belongs to: its target, else the station's own track number.
    pub(crate) fn key<'p>(config: &Config, plot: &'p Plot) -> Option<std::borrow::Cow<'p, str>> {
        match (&plot.target, plot.track) {
            (Some(t), _) => Some(std::borrow::Cow::Borrowed(t)),
            (None, Some(n)) => Some(format!("{}/{n}", config.network.radar(plot.radar).id).into()),
            (None, None) => None,
        }
    }

    /// Feeds one plot corrected with `bias`.
    pub(crate) fn feed(
        &mut self,
        config: &Config,
        plot: &Plot,
        bias: &BiasVector,
        received: Instant,
    ) -> Fed {
        let radar = config.network.radar(plot.radar);
        let reported = plot.height.map(|h| h.resolve_m(&config.network.atmosphere));
        let alt = reported.unwrap_or(0.0);
        let Some(corrected) = radar.site.locate(bias, plot.range_m, plot.azimuth_rad, alt) else {
            return Fed::Untracked;
        };
        let Some(key) = Self::key(config, plot) else {
            return Fed::Untracked;
        };
        let cov3 = corrected.covariance(radar.range_sigma_m, radar.azimuth_sigma_rad);
        let last = LastPlot {
            time_s: plot.time_s,
            range_m: plot.range_m,
            azimuth_rad: plot.azimuth_rad,
            altitude_m: alt,
            bias: *bias,
        };
        let Some(track) = self.tracks.get_mut(key.as_ref()) else {
            let started = self
                .started_by
                .get(plot.radar.index())
                .copied()
                .unwrap_or(0);
            if self.tracks.len() >= self.max_tracks || started >= self.max_per_radar {
                return Fed::TableFull;
            }
            if self.started_by.len() <= plot.radar.index() {
                self.started_by.resize(plot.radar.index() + 1, 0);
            }
            self.started_by[plot.radar.index()] += 1;
            let e = east_north_projection(self.frame, &corrected.position);
            let mut track = Track::new(
                self.frame,
                &corrected.position,
                plot.time_s,
                &(e * cov3 * e.transpose()),
                plot.radar,
                received,
            );
            track.altitude_m = alt;
            track.reported_altitude_m = reported;
            track.views.push((plot.radar, last));
            self.tracks.insert(key.into_owned().into_boxed_str(), track);
            return Fed::Tracked;
        };
        let dt = plot.time_s - track.time;
        if dt < -MAX_LATENESS_S {
            return Fed::Untracked;
        }
        track.received = received;
        let r = track.projection * cov3 * track.projection.transpose();
        let z = track.projection * (corrected.position - track.origin);
        if dt > 0.0 {
            track.predict(dt);
            track.time = plot.time_s;
        }
        track.update(z, &r);
        track.altitude_m = alt;
        track.reported_altitude_m = reported.or(track.reported_altitude_m);
        match track.views.iter_mut().find(|(r, _)| *r == plot.radar) {
            Some((_, v)) => *v = last,
            None => track.views.push((plot.radar, last)),
        }
        Fed::Tracked
    }

    /// Drops tracks with no plot for the timeout: before the data time `now_s` (the
    /// network's clock, which no single station moves), or, should the data stop
    /// altogether, before the wall clock `wall`.
    pub(crate) fn age_out(&mut self, now_s: Option<f64>, wall: Instant) -> usize {
        let limit = now_s.map_or(f64::NEG_INFINITY, |t| t - self.timeout_s);
        let timeout = std::time::Duration::from_secs_f64(self.timeout_s);
        let before = self.tracks.len();
        let started_by = &mut self.started_by;
        self.tracks.retain(|_, t| {
            let keep = t.time >= limit && wall.saturating_duration_since(t.received) <= timeout;
            if !keep {
                started_by[t.creator.index()] -= 1;
            }
            keep
        });
        before - self.tracks.len()
    }

    pub(crate) fn view(&self, config: &Config, key: &str, detail: bool) -> Option<TrackView> {
        let t = self.tracks.get(key)?;
        let p = t.origin + t.projection.transpose() * Vector2::new(t.x[0], t.x[1]);
        let position = match self.frame {
            Frame::Flat => Position {
                alt_m: t.reported_altitude_m,
                ..Position::from_common(self.frame, &p)
            },
            Frame::Wgs84 => {
                let g = ecef_to_geodetic(&p);
                let mut pos = Position::from_common(self.frame, &p);
                // The plane is tangent at the origin: keep the plots' height.
                pos.alt_m = Some(t.altitude_m);
                pos.lat_deg = Some(g.lat_rad.to_degrees());
                pos
            }
        };
        // Velocity east/north at the track's own position.
        let (ve, vn) = match self.frame {
            Frame::Flat => (t.x[2], t.x[3]),
            Frame::Wgs84 => {
                let v = t.projection.transpose() * Vector2::new(t.x[2], t.x[3]);
                let g = ecef_to_geodetic(&p);
                let b = enu_basis(g.lat_rad, g.lon_rad);
                (b.column(0).dot(&v), b.column(1).dot(&v))
            }
        };
        Some(TrackView {
            target: key.to_string(),
            time: t.time,
            position,
            vx_mps: ve,
            vy_mps: vn,
            position_sigma_m: ((t.p[(0, 0)] + t.p[(1, 1)]) / 2.0).sqrt(),
            radars: t
                .views
                .iter()
                .filter(|(_, v)| t.time - v.time_s <= VIEW_SPAN_S)
                .map(|(r, _)| config.network.radar(*r).id.clone())
                .collect(),
            updates: t.updates,
            detail: detail.then(|| {
                t.views
                    .iter()
                    .filter(|(_, v)| t.time - v.time_s <= VIEW_SPAN_S)
                    .filter_map(|(r, v)| {
                        let site = &config.network.radar(*r).site;
                        let at = |b: &BiasVector| {
                            site.locate(b, v.range_m, v.azimuth_rad, v.altitude_m)
                                .map(|l| Position::from_common(self.frame, &l.position))
                        };
                        Some(RadarView {
                            radar: config.network.radar(*r).id.clone(),
                            time: v.time_s,
                            raw: at(&BiasVector::zeros())?,
                            corrected: at(&v.bias)?,
                        })
                    })
                    .collect()
            }),
        })
    }

    pub(crate) fn views(&self, config: &Config, detail: bool) -> Vec<TrackView> {
        let mut keys: Vec<&Box<str>> = self.tracks.keys().collect();
        keys.sort();
        keys.into_iter()
            .filter_map(|k| self.view(config, k, detail))
            .collect()
    }
}

/// Time span of recent data the quality figure looks at.
pub(crate) const QUALITY_SPAN_S: f64 = 120.0;

/// Distances between radars' time-aligned pictures of the same targets.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub(crate) struct Quality {
    /// Aligned pairs measured.
    pub(crate) pairs: usize,
    pub(crate) targets: usize,
    pub(crate) raw_median_m: Option<f64>,
    pub(crate) raw_p95_m: Option<f64>,
    pub(crate) corrected_median_m: Option<f64>,
    pub(crate) corrected_p95_m: Option<f64>,
}

/// Quality over the observations (typically the last minutes of the buffer).
pub(crate) fn quality(config: &Config, obs: &Observations, biases: &[BiasVector]) -> Quality {
    let zero = vec![BiasVector::zeros(); config.network.radars.len()];
    let mut raw = Vec::new();
    let mut corrected = Vec::new();
    let mut targets = std::collections::HashSet::new();
    let max_gap = config.network.registration.max_gap_s;
    for s in 0..config.network.radars.len() {
        for r in 0..s {
            let (subject, reference) = (&obs.radars[s], &obs.radars[r]);
            for (target, srange, rrange) in subject.by_target.common(&reference.by_target) {
                let ref_samples = &reference.samples[rrange.clone()];
                let times = &reference.times[rrange.clone()];
                for p in &subject.samples[srange.clone()] {
                    let Some(seg) = align(times, p.time_s, max_gap) else {
                        continue;
                    };
                    targets.insert(target);
                    for (biases, out) in [(&zero[..], &mut raw), (biases, &mut corrected)] {
                        let loc = |radar: usize, q: &crate::alignment::PlotSample| {
                            config.network.radars[radar]
                                .site
                                .locate(&biases[radar], q.range_m, q.azimuth_rad, q.altitude_m)
                                .map(|l| l.position)
                        };
                        let (Some(ps), Some(p0), Some(p1)) = (
                            loc(s, p),
                            loc(r, &ref_samples[seg.k0]),
                            loc(r, &ref_samples[seg.k1]),
                        ) else {
                            continue;
                        };
                        let pr = p0 * (1.0 - seg.alpha) + p1 * seg.alpha;
                        let e = east_north_projection(config.network.frame, &pr);
                        out.push((e * (ps - pr)).norm());
                    }
                }
            }
        }
    }
    raw.sort_by(f64::total_cmp);
    corrected.sort_by(f64::total_cmp);
    Quality {
        pairs: raw.len(),
        targets: targets.len(),
        raw_median_m: percentile(&raw, 0.5),
        raw_p95_m: percentile(&raw, 0.95),
        corrected_median_m: percentile(&corrected, 0.5),
        corrected_p95_m: percentile(&corrected, 0.95),
    }
}
