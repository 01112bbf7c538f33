//! The simulation itself: targets flown along their paths, each radar's antenna passing
//! them once a scan, plots measured with the true biases and noise, references with
//! their faults.

use std::f64::consts::TAU;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use crate::domain::params::Param;
use crate::domain::{Detection, Plot, RadarIdx, ReferencePoint};
use crate::geometry::{Frame, Geodetic, geodetic_to_ecef};
use crate::network::Network;

use super::spec::{BiasChangeSpec, TargetSpec};
use super::trajectory::Trajectory;
use super::{Setup, SimOutput, Truth};

/// A moving target, true position in the common frame at a time.
pub(super) enum Mover<'a> {
    Kinematic(&'a TargetSpec),
    Replay(&'a Trajectory),
}

pub(super) struct Target<'a> {
    id: String,
    mover: Mover<'a>,
    span: (f64, f64),
}

impl Target<'_> {
    /// Common-frame position and ellipsoidal height at `t`, if the target flies then.
    fn at(&self, scenario: &Setup, t: f64) -> Option<(Vector3<f64>, f64)> {
        if t < self.span.0 || t > self.span.1 {
            return None;
        }
        match &self.mover {
            Mover::Kinematic(spec) => {
                let dt = t - scenario.span().0 - spec.start_s;
                let h0 = spec.heading_deg.to_radians();
                let w = spec.turn_rate_deg_s.to_radians();
                let v = spec.speed_mps;
                let (e, n) = if spec.kind == "turning" && w.abs() > 1e-12 {
                    let h = h0 + w * dt;
                    (
                        spec.x_m + v / w * (h0.cos() - h.cos()),
                        spec.y_m + v / w * (h.sin() - h0.sin()),
                    )
                } else {
                    (spec.x_m + v * dt * h0.sin(), spec.y_m + v * dt * h0.cos())
                };
                Some((
                    plane_to_common(scenario, e, n, spec.altitude_m),
                    spec.altitude_m,
                ))
            }
            Mover::Replay(traj) => traj.at(t).map(|g| (geodetic_to_ecef(g), g.height_m)),
        }
    }
}

/// Scenario plane (east/north metres, height) to the common frame.
pub(super) fn plane_to_common(s: &Setup, east_m: f64, north_m: f64, height_m: f64) -> Vector3<f64> {
    match s.network.frame {
        Frame::Flat => Vector3::new(east_m, north_m, 0.0),
        Frame::Wgs84 => {
            let lat0 = s.simulation.origin_lat_deg.unwrap_or(0.0).to_radians();
            let lon0 = s.simulation.origin_lon_deg.unwrap_or(0.0).to_radians();
            let (m, n) = crate::geometry::radii_of_curvature(lat0);
            geodetic_to_ecef(Geodetic {
                lat_rad: lat0 + north_m / m,
                lon_rad: lon0 + east_m / (n * lat0.cos()),
                height_m,
            })
        }
    }
}

/// When scan `k` sees the target: the beam (at azimuth 0 at `scan0`) passes the target's
/// true azimuth once per scan; a few fixed-point steps follow the target's motion. In
/// synchronous mode the instant is the scan start itself. `None` as well when the first
/// step finds the target more than `out_of_reach_m` away: it cannot be in coverage at
/// the hit (what makes a continental network's simulation fast: most targets are far
/// from most radars).
#[allow(clippy::too_many_arguments)]
pub(super) fn hit_time(
    s: &Setup,
    target: &Target,
    site: &crate::geometry::SiteGeometry,
    site_offset: (f64, f64),
    period: f64,
    phase: f64,
    t_start: f64,
    k: i64,
    out_of_reach_m: f64,
) -> Option<(f64, Vector3<f64>, f64)> {
    if s.simulation.synchronous_period_s.is_some() {
        let t = t_start + k as f64 * period;
        return target.at(s, t).map(|(p, h)| (t, p, h));
    }
    let scan0 = t_start + k as f64 * period - phase / TAU * period;
    let mut t = scan0 + period / 2.0;
    for step in 0..4 {
        let (p, _) = target.at(s, t)?;
        let (range, az) = site.observe(site_offset.0, site_offset.1, &p);
        if step == 0 && range > out_of_reach_m {
            return None;
        }
        t = scan0 + az / TAU * period;
    }
    target.at(s, t).map(|(p, h)| (t, p, h))
}

/// What every radar's plots are drawn from: the scenario, its targets and who they are.
struct World<'a> {
    s: &'a Setup<'a>,
    t_start: f64,
    t_end: f64,
    targets: Vec<Target<'a>>,
    /// Whether each target has a Mode S transponder (its address in the plots).
    mode_s: Vec<bool>,
    /// Whether each target replies with a Mode 3/A code (every transponder does).
    coded: Vec<bool>,
    /// Whether each target is a GPS/ADS-B reference aircraft.
    referenced: Vec<bool>,
    /// 1 with noise, 0 for a noise-free scenario.
    noise: f64,
}

/// The random streams, drawn in a fixed order: the measurements from `rng`, identities
/// from a stream of their own so that the measurements stay those of the same scenario
/// with full identities.
struct Draws {
    rng: rand::rngs::StdRng,
    id_rng: rand::rngs::StdRng,
    /// Which plots are PSR-only: its own stream, so a scenario without primary channels
    /// draws what it always drew.
    psr_rng: rand::rngs::StdRng,
    unit: Normal<f64>,
}

/// A radar's primary channel as simulated: the share of plots it alone detects, its
/// bias, noise, and the entry its plots are registered under.
struct PsrSensor {
    share: f64,
    /// The primary's range offset, azimuth offset and range gain (internal units).
    bias: crate::domain::BiasVector,
    entry: RadarIdx,
    range_sigma_m: f64,
    azimuth_sigma_rad: f64,
}

/// One radar as simulated: its truth, antenna and noise.
struct Sensor<'a> {
    radar: usize,
    spec: &'a super::spec::SimRadar,
    site: &'a crate::geometry::SiteGeometry,
    bias: crate::domain::BiasVector,
    changes: Vec<(&'a BiasChangeSpec, crate::domain::BiasVector)>,
    phase: f64,
    period: f64,
    range_sigma_m: f64,
    azimuth_sigma_rad: f64,
    /// How far the site moves with the bias changes, at most.
    site_moves_m: f64,
    psr: Option<PsrSensor>,
}

impl Sensor<'_> {
    /// The radar's bias at a true time.
    fn bias_at(&self, t: f64, t_start: f64) -> crate::domain::BiasVector {
        self.changes
            .iter()
            .fold(self.bias, |b, (c, by)| b + by * c.share(t - t_start))
    }
}

pub(super) fn simulate(s: &Setup, seed: u64) -> SimOutput {
    let mut draws = Draws {
        rng: rand::rngs::StdRng::seed_from_u64(seed),
        id_rng: rand::rngs::StdRng::seed_from_u64(seed ^ 0x1D_E471),
        psr_rng: rand::rngs::StdRng::seed_from_u64(seed ^ 0x05_A2_0B),
        unit: Normal::new(0.0, 1.0).expect("unit normal"),
    };
    let world = world(s, &mut draws);
    let mut plots = Vec::new();
    let mut truth = std::collections::BTreeMap::new();
    for sr in &s.simulation.radar {
        truth.insert(sr.id.clone(), sr.truth);
        let channel = s.network.psr_channel(RadarIdx(
            s.network.radar_index(&sr.id).expect("validated at load"),
        ));
        if let (Some(psr), Some(c)) = (&sr.psr, channel) {
            truth.insert(s.network.radar(c).id.clone(), psr.bias_on(&sr.truth));
        }
        let sensor = sensor(s, sr, &mut draws);
        for (ti, target) in world.targets.iter().enumerate() {
            target_plots(&world, &sensor, ti, target, &mut draws, &mut plots);
        }
    }
    plots.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    let (references, faulty_references) = references(&world, &mut draws);
    let truth = Truth {
        frame: s.network.frame,
        master: s.network.radars[s.network.master].id.clone(),
        radars: truth,
        targets: world.targets.len(),
        plots: plots.len(),
        references: references.len(),
        faulty_references,
    };
    SimOutput {
        plots,
        references,
        truth,
    }
}

/// The targets, their transponders and which of them carry GPS/ADS-B references.
fn world<'a>(s: &'a Setup<'a>, draws: &mut Draws) -> World<'a> {
    let (t_start, t_end) = s.span();
    let sim = &s.simulation;
    let mut targets: Vec<Target> = sim
        .target
        .iter()
        .map(|spec| Target {
            id: spec.id.clone(),
            mover: Mover::Kinematic(spec),
            span: (
                t_start + spec.start_s,
                spec.end_s.map_or(t_end, |e| t_start + e).min(t_end),
            ),
        })
        .collect();
    targets.extend(s.trajectories.iter().map(|tr| Target {
        id: tr.icao24.clone(),
        mover: Mover::Replay(tr),
        span: (tr.start_s().max(t_start), tr.end_s().min(t_end)),
    }));
    // One draw per aircraft: Mode S above `without_mode_s`, no transponder at all below
    // `primary_aircraft`, Mode 3/A only between.
    let draw: Vec<f64> = targets
        .iter()
        .map(|_| draws.id_rng.r#gen::<f64>())
        .collect();
    let mode_s: Vec<bool> = draw
        .iter()
        .map(|&u| u >= sim.identity.without_mode_s)
        .collect();
    let coded: Vec<bool> = draw
        .iter()
        .map(|&u| {
            u >= sim
                .identity
                .primary_aircraft
                .min(sim.identity.without_mode_s)
        })
        .collect();
    // ADS-B needs a Mode S transponder, and `count` is of the aircraft that have one.
    let referenced: Vec<bool> = match &sim.reference {
        None => vec![false; targets.len()],
        Some(spec) => {
            let equipped: Vec<usize> = (0..targets.len()).filter(|&i| mode_s[i]).collect();
            (0..targets.len())
                .map(|i| {
                    mode_s[i]
                        && match spec.count {
                            Some(n) => equipped.iter().position(|&e| e == i).is_some_and(|k| k < n),
                            None => {
                                spec.targets.is_empty()
                                    || spec.targets.iter().any(|t| *t == targets[i].id.as_ref())
                            }
                        }
                })
                .collect()
        }
    };
    World {
        s,
        t_start,
        t_end,
        targets,
        mode_s,
        coded,
        referenced,
        noise: if sim.noise { 1.0 } else { 0.0 },
    }
}

/// A radar's truth, antenna phase and noise.
fn sensor<'a>(s: &'a Setup<'a>, sr: &'a super::spec::SimRadar, draws: &mut Draws) -> Sensor<'a> {
    let radar = s.network.radar_index(&sr.id).expect("validated at load");
    let rc = &s.network.radars[radar];
    let changes: Vec<(&BiasChangeSpec, crate::domain::BiasVector)> = s
        .simulation
        .change
        .iter()
        .filter(|c| c.radar == sr.id)
        .map(|c| (c, c.by.to_internal()))
        .collect();
    let site_moves_m = changes
        .iter()
        .map(|(_, by)| by[Param::SiteEast.slot()].abs() + by[Param::SiteNorth.slot()].abs())
        .sum();
    Sensor {
        radar,
        spec: sr,
        site: &rc.site,
        bias: sr.truth.to_internal(),
        changes,
        phase: draws.rng.gen_range(0.0..TAU),
        period: s
            .simulation
            .synchronous_period_s
            .unwrap_or(sr.scan_period_s),
        range_sigma_m: sr.range_sigma_m.unwrap_or(rc.range_sigma_m),
        azimuth_sigma_rad: sr
            .azimuth_sigma_deg
            .map_or(rc.azimuth_sigma_rad, f64::to_radians),
        site_moves_m,
        psr: sr.psr.as_ref().map(|p| psr_sensor(s, RadarIdx(radar), p)),
    }
}

/// The primary channel of `radar` as simulated: registered under the network's channel
/// where it has one (under the radar itself otherwise, marked PSR).
fn psr_sensor(s: &Setup, radar: RadarIdx, p: &super::spec::SimPsr) -> PsrSensor {
    let entry = crate::network::Routes::of(s.network).route(radar, Some(Detection::Psr));
    let rc = s.network.radar(entry);
    let truth = crate::domain::NamedParams {
        range_offset_m: p.range_offset_m,
        azimuth_offset_deg: p.azimuth_offset_deg,
        range_gain: p.range_gain,
        ..Default::default()
    };
    PsrSensor {
        share: p.share,
        bias: truth.to_internal(),
        entry,
        range_sigma_m: p.range_sigma_m.unwrap_or(rc.range_sigma_m),
        azimuth_sigma_rad: p
            .azimuth_sigma_deg
            .map_or(rc.azimuth_sigma_rad, f64::to_radians),
    }
}

/// The plots of target `ti` by one radar: one a scan where it is in coverage and seen.
fn target_plots(
    w: &World,
    sensor: &Sensor,
    ti: usize,
    target: &Target,
    draws: &mut Draws,
    plots: &mut Vec<Plot>,
) {
    let (s, sr, period) = (w.s, sensor.spec, sensor.period);
    // The hit is within a period of the first step's instant: a target farther than the
    // coverage plus what it flies in a period (and the site moves) is out of coverage
    // then too. The plane-to-ellipsoid mapping stretches the east/north metres by less
    // than two; a replayed trajectory has no bound.
    let out_of_reach_m = match (&target.mover, s.network.frame) {
        (Mover::Kinematic(spec), frame) => {
            let stretch = if frame == Frame::Flat { 1.0 } else { 2.0 };
            sr.coverage_m + stretch * spec.speed_mps.abs() * period + sensor.site_moves_m + 1.0
        }
        (Mover::Replay(_), _) => f64::INFINITY,
    };
    let site_offset = (
        sensor.bias[Param::SiteEast.slot()],
        sensor.bias[Param::SiteNorth.slot()],
    );
    let first = ((target.span.0 - w.t_start) / period).floor() as i64 - 1;
    let last = ((target.span.1 - w.t_start) / period).ceil() as i64 + 1;
    for k in first.max(0)..=last {
        let Some((t, p, h)) = hit_time(
            s,
            target,
            sensor.site,
            site_offset,
            period,
            sensor.phase,
            w.t_start,
            k,
            out_of_reach_m,
        ) else {
            continue;
        };
        if t < w.t_start || t > w.t_end {
            continue;
        }
        if let Some(plot) = measure(w, sensor, ti, target, (t, p, h), draws) {
            plots.push(plot);
        }
    }
}

/// The plot of one hit at true time `t`, position `p`, height `h`; `None` where the radar
/// does not see it (out of range, below the horizon, missed, or at no range).
fn measure(
    w: &World,
    sensor: &Sensor,
    ti: usize,
    target: &Target,
    (t, p, h): (f64, Vector3<f64>, f64),
    draws: &mut Draws,
) -> Option<Plot> {
    let (s, sr, sim) = (w.s, sensor.spec, &w.s.simulation);
    let mut b = sensor.bias_at(t, w.t_start);
    let (east, north) = (b[Param::SiteEast.slot()], b[Param::SiteNorth.slot()]);
    let (range, az) = sensor.site.observe(east, north, &p);
    if range > sr.coverage_m || range < sr.min_range_m.max(1.0) {
        return None;
    }
    if s.network.frame == Frame::Wgs84 && sensor.site.elevation(&p) < 0.0 {
        return None;
    }
    if sim.detection_probability < 1.0 && draws.rng.r#gen::<f64>() > sim.detection_probability {
        return None;
    }
    // A plot the secondary missed: the primary's range and azimuth terms and noise.
    let psr = sensor
        .psr
        .as_ref()
        .filter(|p| draws.psr_rng.r#gen::<f64>() < p.share);
    let (range_sigma_m, azimuth_sigma_rad) = match psr {
        Some(p) => {
            for param in [Param::RangeOffset, Param::AzimuthOffset, Param::RangeGain] {
                b[param.slot()] = p.bias[param.slot()];
            }
            (p.range_sigma_m, p.azimuth_sigma_rad)
        }
        None => (sensor.range_sigma_m, sensor.azimuth_sigma_rad),
    };
    let lied = !w.referenced[ti]
        && ((ti + 1) as f64 * sr.lie_share).floor() > (ti as f64 * sr.lie_share).floor();
    let lie_m = if lied { sr.lie_range_m } else { 0.0 };
    let range_m = (1.0 + b[Param::RangeGain.slot()]) * range
        + b[Param::RangeOffset.slot()]
        + lie_m
        + w.noise * range_sigma_m * draws.unit.sample(&mut draws.rng);
    let azimuth = (az
        + b[Param::AzimuthOffset.slot()]
        + w.noise * azimuth_sigma_rad * draws.unit.sample(&mut draws.rng))
    .rem_euclid(TAU);
    // Next to the site a negative range offset gives no plot, as no radar reports a
    // range at or below zero (the service refuses one).
    if range_m <= 0.0 {
        return None;
    }
    let ident = &sim.identity;
    let primary = ident.primary_only > 0.0 && draws.id_rng.r#gen::<f64>() < ident.primary_only;
    let height = match &sim.atmosphere {
        Some(a) => crate::domain::Height::Pressure(a.truth.pressure_altitude_m(h)),
        None => crate::domain::Height::Geometric(h),
    };
    let per_code = ident.aircraft_per_code.max(1);
    let radar = sensor.radar;
    Some(Plot {
        radar: psr.map_or(RadarIdx(radar), |p| p.entry),
        time_s: t + b[Param::TimeOffset.slot()] + sr.clock_drift_s_per_h * (t - w.t_start) / 3600.0,
        range_m,
        azimuth_rad: if azimuth >= TAU { 0.0 } else { azimuth },
        target: (w.mode_s[ti] && !primary).then(|| target.id.as_str().into()),
        height: Some(height),
        mode3a: if primary || psr.is_some() || !w.coded[ti] {
            None
        } else {
            crate::domain::Mode3A::new(((ti / per_code) * 7 + 0o1000) as u16 % 0o10000)
        },
        // Each radar numbers its tracks its own way.
        track: ident
            .track_numbers
            .then_some((radar as u32 * 1013 + ti as u32 * 17 + 1) % 65_536),
        detection: psr.map(|_| Detection::Psr),
    })
}

/// The GPS/ADS-B references of the referenced targets, each `period_s`, with the faults
/// the scenario gives them; and the faulty aircraft's ids.
fn references(w: &World, draws: &mut Draws) -> (Vec<ReferencePoint>, Vec<String>) {
    let s = w.s;
    let mut references = Vec::new();
    let mut faulty = Vec::new();
    let Some(spec) = &s.simulation.reference else {
        return (references, faulty);
    };
    let referenced = w
        .targets
        .iter()
        .enumerate()
        .filter(|(i, _)| w.referenced[*i]);
    for (k, (_, target)) in referenced.enumerate() {
        let (fault_e, fault_n) = spec.fault_of(k);
        if (fault_e, fault_n) != (0.0, 0.0) {
            faulty.push(target.id.to_string());
        }
        let mut t = target.span.0;
        while t <= target.span.1 {
            if let Some((p, h)) = target.at(s, t) {
                let de = w.noise * spec.sigma_m * draws.unit.sample(&mut draws.rng) + fault_e;
                let dn = w.noise * spec.sigma_m * draws.unit.sample(&mut draws.rng) + fault_n;
                let position = match s.network.frame {
                    Frame::Flat => p + Vector3::new(de, dn, 0.0),
                    Frame::Wgs84 => {
                        let g = crate::geometry::ecef_to_geodetic(&p);
                        let basis = crate::geometry::enu_basis(g.lat_rad, g.lon_rad);
                        let moved = p + basis.column(0) * de + basis.column(1) * dn;
                        let mg = crate::geometry::ecef_to_geodetic(&moved);
                        geodetic_to_ecef(Geodetic { height_m: h, ..mg })
                    }
                };
                let baro_offset_m = s
                    .simulation
                    .atmosphere
                    .as_ref()
                    .filter(|a| a.adsb_baro)
                    .map(|a| h - a.truth.pressure_altitude_m(h));
                references.push(ReferencePoint {
                    time_s: t + spec.latency_s,
                    target: target.id.as_str().into(),
                    position,
                    sigma_m: spec.sigma_m,
                    baro_offset_m,
                    shortfall: None,
                });
            }
            t += spec.period_s;
        }
    }
    references.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    (references, faulty)
}

/// The seed's flat plane for a wgs84 network: sites and reference positions projected
/// onto the tangent plane at the sites' centroid, plots unchanged (slant range taken as
/// plane range). Shows what the flat approximation costs at long baselines.
pub fn flat_equivalent(network: &Network, output: &SimOutput) -> (Network, SimOutput) {
    let centroid = network
        .radars
        .iter()
        .map(|r| r.site.origin)
        .sum::<Vector3<f64>>()
        / network.radars.len() as f64;
    let g = crate::geometry::ecef_to_geodetic(&centroid);
    let plane = crate::geometry::SiteGeometry::geodetic(g.lat_rad, g.lon_rad, 0.0);
    let project = |p: &Vector3<f64>| {
        let (x, y) = plane.to_tangent_plane(p);
        Vector3::new(x, y, 0.0)
    };
    let mut flat = network.clone();
    flat.frame = Frame::Flat;
    for r in &mut flat.radars {
        let p = project(&r.site.origin);
        r.site = crate::geometry::SiteGeometry::flat(p.x, p.y);
    }
    let mut out = output.clone();
    for r in &mut out.references {
        r.position = project(&r.position);
    }
    (flat, out)
}
