//! From the file as written to the validated model: every key checked, a refusal naming
//! the key and the reason.

use std::collections::HashSet;

use crate::domain::RadarIdx;
use crate::domain::params::ParamMask;
use crate::geometry::{Frame, SiteGeometry};
use crate::network::PsrChannel;

use super::raw::{RawAuth, RawFile, RawNetwork, RawPsr, RawRadar, RawToken};
use super::{
    AsterixConfig, Backend, ClusterConfig, Config, ConfigError, Network, NoiseWeighting,
    RadarConfig, RegistrationConfig, ServerConfig, invalid,
};

pub(super) fn database_url(url: &str) -> Result<(), ConfigError> {
    Backend::of(url).map(drop).ok_or_else(|| {
        invalid(
            "server.database",
            "expected sqlite://PATH or postgres://USER@HOST/DATABASE",
        )
    })
}

pub(super) fn validate_asterix(a: &AsterixConfig) -> Result<(), ConfigError> {
    for (i, m) in a.multicast.iter().enumerate() {
        if !m.group.is_multicast() {
            return Err(invalid(
                format!("asterix.multicast[{i}].group"),
                format!("{} is not a multicast group", m.group),
            ));
        }
    }
    if a.min_nacp > 11 {
        return Err(invalid("asterix.min_nacp", "NACp runs from 0 to 11"));
    }
    if a.min_nucp > 9 {
        return Err(invalid("asterix.min_nucp", "NUCp runs from 0 to 9"));
    }
    if a.min_nic > 11 {
        return Err(invalid("asterix.min_nic", "NIC runs from 0 to 11"));
    }
    if a.min_sil > 3 {
        return Err(invalid("asterix.min_sil", "SIL runs from 0 to 3"));
    }
    positive("asterix.cat062_period_s", a.cat062_period_s)?;
    positive("asterix.cat063_period_s", a.cat063_period_s)?;
    positive("asterix.cat063_silence_s", a.cat063_silence_s)
}

pub(super) fn ips(key: &str, list: Vec<String>) -> Result<Vec<std::net::IpAddr>, ConfigError> {
    list.iter()
        .map(|s| s.parse().map_err(|e| invalid(key, format!("{s:?}: {e}"))))
        .collect()
}

pub(super) fn validate_auth(
    a: RawAuth,
    radars: &[RadarConfig],
    env: &std::collections::HashMap<String, String>,
) -> Result<crate::infra::auth::AuthConfig, ConfigError> {
    use crate::infra::auth::{AuthConfig, Operator, Station, TokenHash};
    let hash = |key: &str, t: &RawToken| -> Result<TokenHash, ConfigError> {
        match (&t.token, &t.token_sha256, &t.token_env) {
            (Some(token), None, None) if token.len() >= 16 => Ok(TokenHash::of(token)),
            (Some(_), None, None) => Err(invalid(key, "a token needs at least 16 characters")),
            (None, Some(h), None) => TokenHash::from_hex(h)
                .ok_or_else(|| invalid(key, "token_sha256 must be 64 hex digits")),
            (None, None, Some(var)) => match env.get(var) {
                Some(token) if token.len() >= 16 => Ok(TokenHash::of(token)),
                Some(_) => Err(invalid(key, format!("${var} needs at least 16 characters"))),
                None => Err(invalid(
                    key,
                    format!("environment variable {var} is not set"),
                )),
            },
            _ => Err(invalid(
                key,
                "give exactly one of token, token_sha256, token_env",
            )),
        }
    };
    let mut stations = Vec::new();
    for (i, t) in a.station.iter().enumerate() {
        let key = format!("auth.station[{i}]");
        let mut allowed = Vec::new();
        for id in t.radars.iter().flatten() {
            let r = radars
                .iter()
                .position(|r| &r.id == id)
                .ok_or_else(|| invalid(format!("{key}.radars"), format!("unknown radar {id:?}")))?;
            allowed.push(crate::domain::RadarIdx(r));
        }
        stations.push(Station {
            name: t.name.clone(),
            hash: hash(&key, t)?,
            radars: allowed,
            references: t.references.unwrap_or(false),
        });
    }
    let mut operators = Vec::new();
    for (i, t) in a.operator.iter().enumerate() {
        let key = format!("auth.operator[{i}]");
        if t.radars.is_some() || t.references.is_some() {
            return Err(invalid(key, "radars and references are for stations"));
        }
        operators.push(Operator {
            name: t.name.clone(),
            hash: hash(&key, t)?,
        });
    }
    let all: Vec<&TokenHash> = stations
        .iter()
        .map(|s| &s.hash)
        .chain(operators.iter().map(|o| &o.hash))
        .collect();
    for (i, h) in all.iter().enumerate() {
        if all[..i].contains(h) {
            return Err(invalid("auth", "two principals share a token"));
        }
    }
    Ok(AuthConfig {
        stations,
        operators,
        operator_reads: a.operator_reads,
    })
}

pub(super) fn finite(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(key, "must be a finite number"))
    }
}

pub(super) fn positive(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, format!("must be a positive number, got {v}")))
    }
}

/// The validated configuration of a file as written, with `env` for the tokens it names.
pub(super) fn validate(
    raw: RawFile,
    env: &std::collections::HashMap<String, String>,
) -> Result<Config, ConfigError> {
    let frame = frame(&raw.network.frame)?;
    let radars = radars(raw.radar, frame, raw.registration.noise)?;
    let master = radars
        .iter()
        .position(|r| r.id == raw.network.master)
        .ok_or_else(|| {
            invalid(
                "network.master",
                format!(
                    "unknown master {:?}: no [[radar]] has this id",
                    raw.network.master
                ),
            )
        })?;
    registration(&raw.registration)?;
    database_url(&raw.server.database)?;
    cluster(&raw.cluster)?;
    server(&raw.server)?;
    let origin = origin(&raw.network, frame)?;
    validate_asterix(&raw.asterix)?;
    atmosphere(&raw.atmosphere)?;
    let auth = validate_auth(raw.auth, &radars, env)?;
    Ok(Config {
        network: Network {
            frame,
            master,
            mode: raw.network.mode,
            radars,
            registration: raw.registration,
            atmosphere: raw.atmosphere,
        },
        auth,
        asterix: raw.asterix,
        origin,
        server: raw.server,
        cluster: raw.cluster,
    })
}

fn frame(name: &str) -> Result<Frame, ConfigError> {
    match name {
        "flat" => Ok(Frame::Flat),
        "wgs84" => Ok(Frame::Wgs84),
        other => Err(invalid(
            "network.frame",
            format!("unknown frame {other:?} (expected \"flat\" or \"wgs84\")"),
        )),
    }
}

/// Every `[[radar]]`, with unique ids and SAC/SIC; `noise` is the registration's default.
fn radars(
    raw: Vec<RawRadar>,
    frame: Frame,
    noise: NoiseWeighting,
) -> Result<Vec<RadarConfig>, ConfigError> {
    if raw.is_empty() {
        return Err(invalid("radar", "at least one [[radar]] is required"));
    }
    // The buffer keeps a plot's radar in 16 bits.
    if raw.len() > usize::from(u16::MAX) {
        return Err(invalid("radar", "at most 65 535 radars"));
    }
    let mut seen = HashSet::new();
    let (raw, psr): (Vec<RawRadar>, Vec<Option<RawPsr>>) = raw
        .into_iter()
        .map(|mut r| {
            let psr = r.psr.take();
            (r, psr)
        })
        .unzip();
    let mut radars = Vec::with_capacity(raw.len());
    for (i, r) in raw.into_iter().enumerate() {
        let key = |k: &str| format!("radar[{i}].{k}");
        if r.id.is_empty() {
            return Err(invalid(key("id"), "must not be empty"));
        }
        if !seen.insert(r.id.clone()) {
            return Err(invalid(key("id"), format!("duplicate radar id {:?}", r.id)));
        }
        let radar = radar(&key, r, frame, noise)?;
        if let Some(id) = radar.sac_sic
            && radars.iter().any(|o: &RadarConfig| o.sac_sic == Some(id))
        {
            return Err(invalid(
                key("sic"),
                format!("sac {} sic {} is already another radar's", id.0, id.1),
            ));
        }
        radars.push(radar);
    }
    // Primary channels follow every radar, so a radar's index is the same with or
    // without them.
    let channels = psr
        .into_iter()
        .enumerate()
        .filter_map(|(i, raw)| Some((i, raw?)));
    for (i, raw) in channels.collect::<Vec<_>>() {
        let key = |k: &str| format!("radar[{i}].psr.{k}");
        let channel = psr_channel(&key, &radars[i], i, raw)?;
        if !seen.insert(channel.id.clone()) {
            return Err(invalid(
                key("range_sigma_m"),
                format!("radar id {:?} is this radar's primary channel", channel.id),
            ));
        }
        radars.push(channel);
    }
    Ok(radars)
}

/// A radar's primary channel: its pedestal's site and clock, its own noise and range and
/// azimuth biases (by default the radar's own set without the site and time offset).
fn psr_channel(
    key: &dyn Fn(&str) -> String,
    radar: &RadarConfig,
    index: usize,
    raw: RawPsr,
) -> Result<RadarConfig, ConfigError> {
    positive(&key("range_sigma_m"), raw.range_sigma_m)?;
    positive(&key("azimuth_sigma_deg"), raw.azimuth_sigma_deg)?;
    let estimate = match &raw.estimate {
        None => radar.estimate.without_pedestal(),
        Some(names) => {
            let mask = ParamMask::from_names(names).map_err(|r| invalid(key("estimate"), r))?;
            if mask != mask.without_pedestal() {
                return Err(invalid(
                    key("estimate"),
                    "site and time_offset are the radar's: its primary channel shares them",
                ));
            }
            mask
        }
    };
    if estimate == ParamMask::NONE {
        return Err(invalid(key("estimate"), "estimates nothing"));
    }
    let combined = match raw.combined.as_deref() {
        None | Some("ssr") => false,
        Some("psr") => true,
        Some(other) => {
            return Err(invalid(
                key("combined"),
                format!("{other:?}: expected \"ssr\" or \"psr\""),
            ));
        }
    };
    Ok(RadarConfig {
        id: format!("{}/psr", radar.id),
        site: radar.site.clone(),
        range_sigma_m: raw.range_sigma_m,
        azimuth_sigma_rad: raw.azimuth_sigma_deg.to_radians(),
        estimate,
        coverage_m: radar.coverage_m,
        // Its plots come in the radar's ASTERIX, from the radar's station.
        sac_sic: None,
        sources: radar.sources.clone(),
        noise: radar.noise,
        psr_of: Some(PsrChannel {
            radar: RadarIdx(index),
            combined,
        }),
    })
}

/// One radar, its keys named by `key`.
fn radar(
    key: &dyn Fn(&str) -> String,
    r: RawRadar,
    frame: Frame,
    noise: NoiseWeighting,
) -> Result<RadarConfig, ConfigError> {
    let site = site(key, &r, frame)?;
    positive(&key("range_sigma_m"), r.range_sigma_m)?;
    positive(&key("azimuth_sigma_deg"), r.azimuth_sigma_deg)?;
    let estimate = match &r.estimate {
        None => ParamMask::default(),
        Some(names) => {
            ParamMask::from_names(names).map_err(|reason| invalid(key("estimate"), reason))?
        }
    };
    if let Some(c) = r.coverage_m {
        positive(&key("coverage_m"), c)?;
    }
    let sac_sic = match (r.sac, r.sic) {
        (Some(a), Some(b)) => Some((a, b)),
        (None, None) => None,
        _ => return Err(invalid(key("sac"), "sac and sic go together")),
    };
    Ok(RadarConfig {
        sources: ips(&key("sources"), r.sources.unwrap_or_default())?,
        sac_sic,
        coverage_m: r.coverage_m,
        id: r.id,
        site,
        range_sigma_m: r.range_sigma_m,
        azimuth_sigma_rad: r.azimuth_sigma_deg.to_radians(),
        estimate,
        noise: r.noise.unwrap_or(noise),
        psr_of: None,
    })
}

/// A radar's site in the network's frame.
fn site(
    key: &dyn Fn(&str) -> String,
    r: &RawRadar,
    frame: Frame,
) -> Result<SiteGeometry, ConfigError> {
    Ok(match frame {
        Frame::Flat => {
            let x = r.x_m.ok_or_else(|| invalid(key("x_m"), "missing site"))?;
            let y = r.y_m.ok_or_else(|| invalid(key("y_m"), "missing site"))?;
            finite(&key("x_m"), x)?;
            finite(&key("y_m"), y)?;
            SiteGeometry::flat(x, y)
        }
        Frame::Wgs84 => {
            let lat = r
                .lat_deg
                .ok_or_else(|| invalid(key("lat_deg"), "missing site"))?;
            let lon = r
                .lon_deg
                .ok_or_else(|| invalid(key("lon_deg"), "missing site"))?;
            let alt = r.alt_m.unwrap_or(0.0);
            if !(-90.0..=90.0).contains(&lat) {
                return Err(invalid(key("lat_deg"), "must be within [-90, 90]"));
            }
            if !(-180.0..=360.0).contains(&lon) {
                return Err(invalid(key("lon_deg"), "must be within [-180, 360]"));
            }
            finite(&key("alt_m"), alt)?;
            SiteGeometry::geodetic(lat.to_radians(), lon.to_radians(), alt)
        }
    })
}

fn registration(g: &RegistrationConfig) -> Result<(), ConfigError> {
    positive("registration.window_s", g.window_s)?;
    positive("registration.max_gap_s", g.max_gap_s)?;
    positive("registration.gate_chi2", g.gate_chi2)?;
    positive("registration.max_condition", g.max_condition)?;
    positive("registration.max_chi2_per_dof", g.max_chi2_per_dof)?;
    positive("registration.interval_s", g.interval_s)?;
    positive("registration.bias_change_sigmas", g.bias_change_sigmas)?;
    positive("registration.association_sigma_m", g.association_sigma_m)?;
    if g.min_pairs == 0 {
        return Err(invalid("registration.min_pairs", "must be at least 1"));
    }
    if g.buffer_max_plots == 0 {
        return Err(invalid(
            "registration.buffer_max_plots",
            "must be at least 1",
        ));
    }
    Ok(())
}

fn cluster(c: &ClusterConfig) -> Result<(), ConfigError> {
    positive("cluster.heartbeat_s", c.heartbeat_s)?;
    if c.takeover_s.is_nan() || c.takeover_s <= 2.0 * c.heartbeat_s {
        return Err(invalid(
            "cluster.takeover_s",
            "must be more than twice cluster.heartbeat_s (a leader's time to notice a lost session)",
        ));
    }
    positive("cluster.lease_ttl_s", c.lease_ttl_s)?;
    if c.lease_ttl_s < 2.0 * c.heartbeat_s {
        return Err(invalid(
            "cluster.lease_ttl_s",
            "must be at least twice cluster.heartbeat_s (a leader renews at least twice a lease)",
        ));
    }
    let name_ok = |n: &str| {
        (1..=48).contains(&n.len())
            && n.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
    };
    if !name_ok(&c.instance) {
        return Err(invalid(
            "cluster.instance",
            format!("{:?}: 1 to 48 letters, digits, '-', '_' or '.'", c.instance),
        ));
    }
    Ok(())
}

fn server(s: &ServerConfig) -> Result<(), ConfigError> {
    positive("server.track_timeout_s", s.track_timeout_s)?;
    positive("server.shutdown_timeout_s", s.shutdown_timeout_s)?;
    positive("server.tcp_idle_timeout_s", s.tcp_idle_timeout_s)?;
    positive("server.tcp_write_timeout_s", s.tcp_write_timeout_s)?;
    positive("server.request_timeout_s", s.request_timeout_s)?;
    positive("server.header_timeout_s", s.header_timeout_s)?;
    positive("server.max_time_ahead_s", s.max_time_ahead_s)?;
    for (key, v) in [
        ("server.tcp_max_connections", s.tcp_max_connections),
        ("server.max_tracks", s.max_tracks),
        ("server.max_tracks_per_radar", s.max_tracks_per_radar),
        ("server.max_target_bytes", s.max_target_bytes),
        ("server.http_max_connections", s.http_max_connections),
        (
            "server.max_connections_per_address",
            s.max_connections_per_address,
        ),
        ("server.tcp_max_unauthenticated", s.tcp_max_unauthenticated),
        (
            "server.tcp_max_unauthenticated_per_address",
            s.tcp_max_unauthenticated_per_address,
        ),
    ] {
        if v == 0 {
            return Err(invalid(key, "must be at least 1"));
        }
    }
    if s.tls_cert.is_some() != s.tls_key.is_some() {
        return Err(invalid(
            "server.tls_cert",
            "tls_cert and tls_key go together",
        ));
    }
    if s.tcp_max_line_bytes < 256 {
        return Err(invalid("server.tcp_max_line_bytes", "must be at least 256"));
    }
    if s.body_limit_bytes == 0 {
        return Err(invalid("server.body_limit_bytes", "must be at least 1"));
    }
    if s.ingest_queue == 0 {
        return Err(invalid("server.ingest_queue", "must be at least 1"));
    }
    Ok(())
}

/// The geodetic origin of a flat frame, when the file gives one.
fn origin(network: &RawNetwork, frame: Frame) -> Result<Option<SiteGeometry>, ConfigError> {
    match (network.origin_lat_deg, network.origin_lon_deg) {
        (Some(lat), Some(lon)) if frame == Frame::Flat => {
            if !(-90.0..=90.0).contains(&lat) || !(-180.0..=360.0).contains(&lon) {
                return Err(invalid("network.origin_lat_deg", "not a position"));
            }
            Ok(Some(SiteGeometry::geodetic(
                lat.to_radians(),
                lon.to_radians(),
                0.0,
            )))
        }
        (None, None) => Ok(None),
        (Some(_), Some(_)) => Err(invalid(
            "network.origin_lat_deg",
            "only the flat frame has an origin",
        )),
        _ => Err(invalid(
            "network.origin_lat_deg",
            "origin_lat_deg and origin_lon_deg go together",
        )),
    }
}

fn atmosphere(atmosphere: &crate::domain::atmosphere::Atmosphere) -> Result<(), ConfigError> {
    if !(800.0..=1100.0).contains(&atmosphere.qnh_hpa) {
        return Err(invalid(
            "atmosphere.qnh_hpa",
            "must be within [800, 1100] hPa",
        ));
    }
    if !(-80.0..=80.0).contains(&atmosphere.temperature_deviation_c) {
        return Err(invalid(
            "atmosphere.temperature_deviation_c",
            "must be within [-80, 80] K",
        ));
    }
    finite(
        "atmosphere.geoid_undulation_m",
        atmosphere.geoid_undulation_m,
    )?;
    Ok(())
}
