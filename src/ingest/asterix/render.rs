//! The way back from domain types to ASTERIX: a plot as the CAT048 report its radar
//! would send, a reference position as a CAT021 report, and whole streams of them packed
//! into datagrams (for `simulate --to udp://` and the tests).

use crate::asterix::cat021::{self, AdsbReport};
use crate::asterix::cat048::{self, Descriptor, FlightLevel, TargetReport};
use crate::asterix::{self, time_of_day, write_block};
use crate::config::Config;
use crate::domain::{Height, Plot, ReferencePoint};
use crate::geometry::{Frame, ecef_to_geodetic};

/// One rendered datagram and how many plots it carries.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    pub datagram: Vec<u8>,
    pub plots: usize,
}

/// A simulator identity as a 24-bit address: six hex digits are taken as they are,
/// any other name is hashed (FNV-1a) into the upper half of the address space.
pub fn address_of(target: &str) -> u32 {
    if target.len() == 6
        && let Ok(a) = u32::from_str_radix(target, 16)
    {
        return a;
    }
    let h = target.bytes().fold(0x811C_9DC5u32, |h, b| {
        (h ^ b as u32).wrapping_mul(0x0100_0193)
    });
    0x80_0000 | (h & 0x7F_FFFF)
}

/// A plot as the CAT048 report its radar would send, `shift_s` added to its time.
pub(crate) fn plot_report(config: &Config, p: &Plot, shift_s: f64) -> Option<TargetReport> {
    let (sac, sic) = config.network.radar(p.radar).sac_sic?;
    Some(TargetReport {
        sac,
        sic,
        time_of_day_s: Some(time_of_day(p.time_s + shift_s)),
        descriptor: Some(Descriptor {
            typ: 5,
            ..Descriptor::default()
        }),
        rho_nm: Some(p.range_m / asterix::NM_M),
        theta_deg: Some(p.azimuth_rad.to_degrees()),
        // A radar reports a flight level: the pressure altitude where the plot has one.
        flight_level: p
            .height
            .map(|h| match h {
                Height::Pressure(m) | Height::Geometric(m) => m,
            })
            .map(|h| FlightLevel {
                fl: asterix::m_to_flight_level(h),
                not_validated: false,
                garbled: false,
            }),
        mode3a: p.mode3a.map(|m| cat048::Mode3A {
            code: m.code(),
            not_validated: false,
            garbled: false,
            smoothed: false,
        }),
        address: p.target.as_deref().map(address_of),
        track_number: p.track.map(|t| (t & 0x0FFF) as u16),
        ..TargetReport::default()
    })
}

/// The NACp whose 95% bound covers a position sigma.
fn nacp_for(sigma_m: f64) -> u8 {
    let bound = sigma_m * 2.4477;
    [
        (3.0, 11),
        (10.0, 10),
        (30.0, 9),
        (92.6, 8),
        (185.2, 7),
        (555.6, 6),
        (926.0, 5),
    ]
    .iter()
    .find(|(epu, _)| bound <= *epu)
    .map_or(4, |(_, n)| *n)
}

/// A reference position as the CAT021 report of a DO-260B transponder; `None` in the
/// flat frame without an origin.
pub(crate) fn reference_report(
    config: &Config,
    r: &ReferencePoint,
    shift_s: f64,
) -> Option<AdsbReport> {
    let g = match config.network.frame {
        Frame::Wgs84 => ecef_to_geodetic(&r.position),
        Frame::Flat => config
            .origin
            .as_ref()?
            .from_tangent_plane(r.position.x, r.position.y, 0.0),
    };
    Some(AdsbReport {
        sac: config.asterix.system_sac,
        sic: config.asterix.system_sic,
        time_of_day_s: Some(time_of_day(r.time_s + shift_s)),
        lat_deg: Some(g.lat_rad.to_degrees()),
        lon_deg: Some(g.lon_rad.to_degrees()),
        address: Some(address_of(&r.target)),
        nucp_or_nic: Some(8),
        nacp: Some(nacp_for(r.sigma_m)),
        sil: Some(3),
        mops_version: Some(2),
        geometric_height_ft: Some(g.height_m / asterix::FT_M),
        flight_level: r
            .baro_offset_m
            .map(|offset| (g.height_m - offset) / asterix::FT_M / 100.0),
        ..AdsbReport::default()
    })
}

/// Renders plots and references, in time order, as datagrams of at most `max_octets`
/// with one block per category run.
pub fn render(
    config: &Config,
    plots: &[Plot],
    references: &[ReferencePoint],
    shift_s: f64,
    max_octets: usize,
) -> Vec<Rendered> {
    let mut items: Vec<(f64, u8, Vec<u8>)> = Vec::with_capacity(plots.len() + references.len());
    for p in plots {
        if let Some(r) = plot_report(config, p, shift_s) {
            let mut rec = Vec::new();
            cat048::encode(&r, &mut rec);
            items.push((p.time_s, cat048::CATEGORY, rec));
        }
    }
    for r in references {
        if let Some(a) = reference_report(config, r, shift_s) {
            let mut rec = Vec::new();
            cat021::encode(&a, &mut rec);
            items.push((r.time_s, cat021::CATEGORY, rec));
        }
    }
    items.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = Vec::new();
    let (mut datagram, mut block, mut cat, mut count) = (Vec::new(), Vec::new(), 0u8, 0usize);
    for (_, c, rec) in items {
        let full = datagram.len() + block.len() + rec.len() + 6 > max_octets;
        if (c != cat || full) && !block.is_empty() {
            write_block(cat, &block, &mut datagram);
            block.clear();
        }
        if full && !datagram.is_empty() {
            out.push(Rendered {
                datagram: std::mem::take(&mut datagram),
                plots: std::mem::take(&mut count),
            });
        }
        cat = c;
        block.extend_from_slice(&rec);
        count += (c == cat048::CATEGORY) as usize;
    }
    if !block.is_empty() {
        write_block(cat, &block, &mut datagram);
    }
    if !datagram.is_empty() {
        out.push(Rendered {
            datagram,
            plots: count,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_are_stable_and_hex_names_kept() {
        assert_eq!(address_of("3C660C"), 0x3C660C);
        assert_eq!(address_of("g1"), address_of("g1"));
        assert_ne!(address_of("g1"), address_of("g2"));
        assert!(address_of("t10") >= 0x80_0000);
    }

    #[test]
    fn nacp_covers_the_sigma() {
        assert_eq!(nacp_for(1.0), 11);
        assert_eq!(nacp_for(10.0), 9);
        assert_eq!(nacp_for(30.0), 8);
        assert_eq!(nacp_for(10_000.0), 4);
    }
}
