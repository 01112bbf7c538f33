//! The ASTERIX tools: `decode` (a capture's records as NDJSON), `replay` (a capture into
//! a running service at recorded or accelerated speed), reading a capture for
//! `estimate`, and rendering simulated plots and references as CAT048 / CAT021 for
//! `simulate --to udp://`.

use std::io::Write;
use std::net::{TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;

use super::CliError;
use crate::asterix::cat021::AdsbReport;
use crate::asterix::cat048::{Descriptor, FlightLevel, TargetReport};
use crate::asterix::pcap::{self, Capture};
use crate::asterix::{self, Event, Message, cat021, cat048, time_of_day, write_block};
use crate::config::Config;
use crate::geometry::{Frame, ecef_to_geodetic};
use crate::ingest::asterix::Translator;
use crate::ingest::{Plot, ReferencePoint};

#[derive(Debug, Args)]
pub struct DecodeArgs {
    /// A pcap or pcapng capture of ASTERIX over UDP, or a raw ASTERIX file.
    pub file: PathBuf,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// A pcap or pcapng capture of ASTERIX over UDP, or a raw ASTERIX file.
    pub file: PathBuf,
    /// Where to send: `udp://HOST:PORT` (one datagram per recorded datagram) or
    /// `tcp://HOST:PORT` (the blocks back to back).
    #[arg(long)]
    pub to: String,
    /// Recorded seconds per wall-clock second; 0 sends as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
}

pub fn read_capture(path: &Path) -> Result<Capture, CliError> {
    let data = std::fs::read(path).map_err(|e| CliError::Io(format!("{}: {e}", path.display())))?;
    pcap::read(&data).map_err(|e| CliError::Io(format!("{}: {e}", path.display())))
}

/// Prints every record of a capture as one JSON line; broken blocks as `{"error": …}`.
pub fn decode(args: &DecodeArgs, out: &mut impl Write) -> Result<(), CliError> {
    let capture = read_capture(&args.file)?;
    let io = |e: std::io::Error| CliError::Io(e.to_string());
    for (i, d) in capture.datagrams.iter().enumerate() {
        let mut lines = Vec::new();
        asterix::decode(&d.payload, |event| {
            let mut v = match event {
                Event::Record {
                    block,
                    message,
                    record,
                } => {
                    let mut v = message.to_json();
                    v["block"] = serde_json::json!(block);
                    v["len"] = serde_json::json!(record.len);
                    v
                }
                Event::OtherCategory(c) => serde_json::json!({"skipped_category": c}),
                Event::Error(e) => {
                    serde_json::json!({"error": e.to_string(), "reason": e.reason()})
                }
            };
            v["datagram"] = serde_json::json!(i);
            if let Some(t) = d.time_s {
                v["capture_time"] = serde_json::json!(t);
            }
            lines.push(v.to_string());
        });
        for l in lines {
            writeln!(out, "{l}").map_err(io)?;
        }
    }
    Ok(())
}

/// The time a recorded datagram stands for: its capture time stamp, or (raw files) the
/// first time of day it carries.
fn datagram_time(d: &pcap::Datagram) -> Option<f64> {
    d.time_s.or_else(|| {
        let mut t = None;
        asterix::decode(&d.payload, |e| {
            if t.is_none()
                && let Event::Record { message, .. } = e
            {
                t = match message {
                    Message::TargetReport(r) => r.time_of_day_s,
                    Message::Service(m) => m.time_of_day_s,
                    Message::Adsb(r) => r.time_of_day_s,
                };
            }
        });
        t
    })
}

/// Sends a capture to a service, pacing by the recorded times.
pub fn replay(args: &ReplayArgs) -> Result<(), CliError> {
    let capture = read_capture(&args.file)?;
    let mut sink = Sink::connect(&args.to)?;
    let start = Instant::now();
    let mut first: Option<f64> = None;
    let mut last = f64::NEG_INFINITY;
    let mut octets = 0usize;
    for d in &capture.datagrams {
        if args.speed > 0.0
            && let Some(mut t) = datagram_time(d)
        {
            // A raw file's times of day wrap at midnight.
            while t < last - 43_200.0 {
                t += 86_400.0;
            }
            last = t;
            let t0 = *first.get_or_insert(t);
            let due = start + Duration::from_secs_f64(((t - t0) / args.speed).max(0.0));
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        sink.send(&d.payload)?;
        octets += d.payload.len();
    }
    sink.finish()?;
    eprintln!(
        "replayed {} datagrams ({octets} octets) in {:.3} s; {} packets in the capture were not UDP",
        capture.datagrams.len(),
        start.elapsed().as_secs_f64(),
        capture.skipped_packets
    );
    Ok(())
}

/// A destination for ASTERIX datagrams.
pub enum Sink {
    Udp(UdpSocket),
    Tcp(std::io::BufWriter<TcpStream>),
}

impl Sink {
    pub fn connect(to: &str) -> Result<Sink, CliError> {
        let io = |e: std::io::Error| CliError::Io(format!("{to}: {e}"));
        if let Some(addr) = to.strip_prefix("udp://") {
            let socket = UdpSocket::bind(if addr.starts_with('[') {
                "[::]:0"
            } else {
                "0.0.0.0:0"
            })
            .map_err(io)?;
            socket.connect(addr).map_err(io)?;
            Ok(Sink::Udp(socket))
        } else if let Some(addr) = to.strip_prefix("tcp://") {
            let stream = TcpStream::connect(addr).map_err(io)?;
            Ok(Sink::Tcp(std::io::BufWriter::new(stream)))
        } else {
            Err(CliError::Io(format!(
                "--to {to:?}: expected udp://HOST:PORT or tcp://HOST:PORT"
            )))
        }
    }

    pub fn send(&mut self, datagram: &[u8]) -> Result<(), CliError> {
        let r = match self {
            Sink::Udp(s) => s.send(datagram).map(|_| ()),
            Sink::Tcp(w) => w.write_all(datagram),
        };
        r.map_err(|e| CliError::Io(e.to_string()))
    }

    pub fn finish(self) -> Result<(), CliError> {
        match self {
            Sink::Udp(_) => Ok(()),
            Sink::Tcp(mut w) => w.flush().map_err(|e| CliError::Io(e.to_string())),
        }
    }
}

/// Plots and references from a capture; times of day resolve against the capture's
/// time stamps, or for a raw file against the previous record's time, starting from
/// `start_s`.
pub fn plots_from_capture(
    config: &Config,
    capture: &Capture,
    start_s: f64,
) -> (Vec<Plot>, Vec<ReferencePoint>, usize) {
    let translator = Translator::new(config);
    let (mut plots, mut refs, mut refused) = (Vec::new(), Vec::new(), 0);
    let mut clock = start_s;
    for d in &capture.datagrams {
        let reference = d.time_s.unwrap_or(clock);
        let decoded = translator.decode(config, &d.payload, reference, None);
        refused += decoded.refused.len() + decoded.errors.len();
        if let Some(p) = decoded.plots.last() {
            clock = p.time_s;
        }
        plots.extend(decoded.plots);
        refs.extend(decoded.references);
    }
    (plots, refs, refused)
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
pub fn plot_report(config: &Config, p: &Plot, shift_s: f64) -> Option<TargetReport> {
    let (sac, sic) = config.radars[p.radar].sac_sic?;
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
        flight_level: p.altitude_m.map(|h| FlightLevel {
            fl: asterix::m_to_flight_level(h),
            not_validated: false,
            garbled: false,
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
pub fn reference_report(config: &Config, r: &ReferencePoint, shift_s: f64) -> Option<AdsbReport> {
    let g = match config.frame {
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
        mops_version: Some(2),
        geometric_height_ft: Some(g.height_m / asterix::FT_M),
        ..AdsbReport::default()
    })
}

/// Renders plots and references, in time order, as datagrams of at most `max_octets`
/// with one block per category run. Each datagram comes with the number of plots in it.
pub fn render(
    config: &Config,
    plots: &[Plot],
    references: &[ReferencePoint],
    shift_s: f64,
    max_octets: usize,
) -> Vec<(Vec<u8>, usize)> {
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
            out.push((std::mem::take(&mut datagram), std::mem::take(&mut count)));
        }
        cat = c;
        block.extend_from_slice(&rec);
        count += (c == cat048::CATEGORY) as usize;
    }
    if !block.is_empty() {
        write_block(cat, &block, &mut datagram);
    }
    if !datagram.is_empty() {
        out.push((datagram, count));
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
