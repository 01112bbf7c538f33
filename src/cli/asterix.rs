//! The ASTERIX tools: `decode` (a capture's records as NDJSON), `replay` (a capture into
//! a running service at recorded or accelerated speed), and reading a capture for
//! `estimate`.

use std::collections::BTreeMap;
use std::io::Write;
use std::net::{TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;

use super::CliError;
use crate::asterix::pcap::{self, Capture};
use crate::asterix::{self, Event, Message};
use crate::config::Config;
use crate::domain::{Plot, ReferencePoint};
use crate::ingest::asterix::Translator;

#[derive(Debug, Args)]
pub struct DecodeArgs {
    /// A pcap or pcapng capture of ASTERIX over UDP, or a raw ASTERIX file.
    pub(crate) file: PathBuf,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// A pcap or pcapng capture of ASTERIX over UDP, or a raw ASTERIX file.
    pub(crate) file: PathBuf,
    /// Where to send: `udp://HOST:PORT` (one datagram per recorded datagram) or
    /// `tcp://HOST:PORT` (the blocks back to back).
    #[arg(long)]
    pub(crate) to: String,
    /// Recorded seconds per wall-clock second; 0 sends as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) speed: f64,
}

pub(crate) fn read_capture(path: &Path) -> Result<Capture, CliError> {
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
                    Message::SensorStatus(s) => s.time_of_day_s,
                };
            }
        });
        t
    })
}

/// Sends a capture to a service, pacing by the recorded times.
pub fn replay(args: &ReplayArgs) -> Result<(), CliError> {
    let capture = read_capture(&args.file)?;
    let mut sink = Destination::connect(&args.to)?;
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
pub(crate) enum Destination {
    Udp(UdpSocket),
    Tcp(std::io::BufWriter<TcpStream>),
}

impl Destination {
    pub(crate) fn connect(to: &str) -> Result<Destination, CliError> {
        let io = |e: std::io::Error| CliError::Io(format!("{to}: {e}"));
        if let Some(addr) = to.strip_prefix("udp://") {
            let socket = UdpSocket::bind(if addr.starts_with('[') {
                "[::]:0"
            } else {
                "0.0.0.0:0"
            })
            .map_err(io)?;
            socket.connect(addr).map_err(io)?;
            Ok(Destination::Udp(socket))
        } else if let Some(addr) = to.strip_prefix("tcp://") {
            let stream = TcpStream::connect(addr).map_err(io)?;
            Ok(Destination::Tcp(std::io::BufWriter::new(stream)))
        } else {
            Err(CliError::Io(format!(
                "--to {to:?}: expected udp://HOST:PORT or tcp://HOST:PORT"
            )))
        }
    }

    pub(crate) fn send(&mut self, datagram: &[u8]) -> Result<(), CliError> {
        let r = match self {
            Destination::Udp(s) => s.send(datagram).map(|_| ()),
            Destination::Tcp(w) => w.write_all(datagram),
        };
        r.map_err(|e| CliError::Io(e.to_string()))
    }

    pub(crate) fn finish(self) -> Result<(), CliError> {
        match self {
            Destination::Udp(_) => Ok(()),
            Destination::Tcp(mut w) => w.flush().map_err(|e| CliError::Io(e.to_string())),
        }
    }
}

/// What a capture gave: its plots and references, and every record not used, by cause.
#[derive(Debug, Default)]
pub(crate) struct CaptureInput {
    pub(crate) plots: Vec<Plot>,
    pub(crate) references: Vec<ReferencePoint>,
    /// Records not used, by reason (decode errors under theirs).
    pub(crate) unused: BTreeMap<&'static str, u64>,
    /// Sources (SAC, SIC) no radar of the configuration is mapped to, with their
    /// record counts.
    pub(crate) unmapped: BTreeMap<(u8, u8), u64>,
}

impl CaptureInput {
    /// One line per cause, for stderr.
    pub(crate) fn report(&self) -> String {
        let short = self
            .references
            .iter()
            .filter(|r| r.shortfall.is_some())
            .count();
        let mut s = format!(
            "asterix: {} plots and {} references used",
            self.plots.len(),
            self.references.len() - short
        );
        if short > 0 {
            s += &format!(
                " ({short} more below the quality minimum: their aircraft are named in the run)"
            );
        }
        if self.unused.is_empty() {
            s += "; every record used";
        }
        for (reason, n) in &self.unused {
            s += &format!("\n  not used: {n} records, {reason}");
        }
        if !self.unmapped.is_empty() {
            let list: Vec<String> = self
                .unmapped
                .iter()
                .map(|((sac, sic), n)| format!("SAC {sac} SIC {sic} ({n} records)"))
                .collect();
            s += &format!(
                "\n  no radar configured (sac/sic in the config) for: {}",
                list.join(", ")
            );
        }
        s
    }
}

/// Plots and references from a capture; times of day resolve against the capture's
/// time stamps, or for a raw file against the previous record's time, starting from
/// `start_s`.
pub(crate) fn plots_from_capture(config: &Config, capture: &Capture, start_s: f64) -> CaptureInput {
    let translator = Translator::new(config);
    let mut input = CaptureInput::default();
    let mut clock = start_s;
    for d in &capture.datagrams {
        let reference = d.time_s.unwrap_or(clock);
        let decoded = translator.decode(config, &d.payload, reference, None);
        for u in &decoded.unused {
            *input.unused.entry(u.reason).or_default() += 1;
            if let Some(source) = u.unmapped {
                *input.unmapped.entry(source).or_default() += 1;
            }
        }
        for e in &decoded.errors {
            *input.unused.entry(e.reason()).or_default() += 1;
        }
        if let Some(p) = decoded.plots.last() {
            clock = p.time_s;
        }
        input.plots.extend(decoded.plots);
        input.references.extend(decoded.references);
    }
    input
}
