//! `gridlock simulate`: a scenario's plots, references and truth, to files or streamed to a
//! running service (NDJSON over TCP, ASTERIX over UDP) at the scenario's pace.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;

use crate::simulate::{Scenario, SimOutput};

use super::progress::Progress;
use super::{CliError, asterix};

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario file (a config plus a `[simulation]` table).
    #[arg(long)]
    pub(crate) scenario: PathBuf,
    /// Folder for plots.ndjson, reference.ndjson and truth.json (and, for a generated
    /// `[simulation.grid]` network, config.toml: the network to estimate with).
    #[arg(long, required_unless_present = "to")]
    pub(crate) out: Option<PathBuf>,
    /// Overrides simulation.seed.
    #[arg(long)]
    pub(crate) seed: Option<u64>,
    /// Stream to a running service instead: `tcp://HOST:PORT` sends the plots as NDJSON,
    /// `udp://HOST:PORT` sends plots and references as ASTERIX CAT048 / CAT021 (radars
    /// need `sac`/`sic`; the flat frame needs `network.origin_*` for references).
    #[arg(long)]
    pub(crate) to: Option<String>,
    /// Plots per second when streaming (0: as fast as the service takes them).
    #[arg(long, default_value_t = 0.0)]
    pub(crate) rate: f64,
    /// Stream the scenario this many times, each copy shifted by its duration.
    #[arg(long, default_value_t = 1)]
    pub(crate) repeat: u32,
    /// With `--to tcp://…`: one connection per station, this many (radar i on
    /// connection i mod N), as a network of stations sends.
    #[arg(long, default_value_t = 1)]
    pub(crate) connections: usize,
    /// Station token, sent as the TCP handshake `{"token": …}` when the service has tokens
    /// (and as the bearer token of `--references-to`).
    #[arg(long)]
    pub(crate) token: Option<String>,
    /// With `--to tcp://…`: also send the scenario's GPS/ADS-B references, to the
    /// service's HTTP API at this address (`http://HOST:PORT`, `POST /api/v1/reference`),
    /// interleaved with the plots in time order, so that the master is calibrated.
    #[arg(long)]
    pub(crate) references_to: Option<String>,
}

pub fn simulate(args: &SimulateArgs) -> Result<SimOutput, CliError> {
    let progress = Progress::new();
    progress.say(&format!("loading {}", args.scenario.display()));
    let scenario = Scenario::load(&args.scenario)?;
    let output = match args.seed {
        Some(seed) => scenario.run_seeded(seed),
        None => scenario.run(),
    };
    if let Some(dir) = &args.out {
        progress.say(&format!("writing {} plots", output.plots.len()));
        write_output(&scenario, &output, dir)?;
    }
    match &args.to {
        Some(to) if to.starts_with("udp://") => stream_asterix(&scenario, &output, to, args.rate)?,
        Some(to) => stream_plots(&scenario, &output, args, to)?,
        None => {}
    }
    Ok(output)
}

/// NDJSON lines rendered once, each split around its time so that a repeat rewrites only
/// the time field.
pub(super) struct TimedLines(Vec<(String, f64, String)>);

impl TimedLines {
    fn new(lines: impl Iterator<Item = (String, f64)>) -> TimedLines {
        TimedLines(
            lines
                .filter_map(|(s, t)| {
                    let i = s.find("\"time\":")? + 7;
                    let j = i + s[i..].find([',', '}'])?;
                    Some((s[..i].to_string(), t, s[j..].to_string()))
                })
                .collect(),
        )
    }

    fn write(
        lines: &[(String, f64, String)],
        shift: f64,
        out: &mut impl Write,
    ) -> std::io::Result<()> {
        // ryu: the shortest round-trip digits, several times faster than `Display`
        // (the generator must outpace the service it loads).
        let mut time = ryu::Buffer::new();
        for (before, t, after) in lines {
            out.write_all(before.as_bytes())?;
            out.write_all(time.format(t + shift).as_bytes())?;
            out.write_all(after.as_bytes())?;
            out.write_all(b"\n")?;
        }
        Ok(())
    }
}

/// References posted to `POST /api/v1/reference` as the plots reach their time.
pub(super) struct ReferenceFeed {
    agent: ureq::Agent,
    url: String,
    token: Option<String>,
    lines: TimedLines,
    /// The next line to send, of the current repeat.
    next: usize,
    sent: u64,
}

impl ReferenceFeed {
    fn new(to: &str, token: Option<String>, lines: TimedLines) -> Result<ReferenceFeed, CliError> {
        let base = to.strip_prefix("http://").ok_or_else(|| {
            CliError::Io(format!("--references-to {to:?}: expected http://HOST:PORT"))
        })?;
        Ok(ReferenceFeed {
            agent: ureq::Agent::new_with_defaults(),
            url: format!("http://{}/api/v1/reference", base.trim_end_matches('/')),
            token,
            lines,
            next: 0,
            sent: 0,
        })
    }

    /// Sends every reference of this repeat up to time `until` (unshifted).
    fn until(&mut self, until: f64, shift: f64) -> Result<(), CliError> {
        let end = self.next + self.lines.0[self.next..].partition_point(|l| l.1 <= until);
        if end == self.next {
            return Ok(());
        }
        let mut body = Vec::new();
        TimedLines::write(&self.lines.0[self.next..end], shift, &mut body)
            .map_err(|e| CliError::Io(e.to_string()))?;
        let mut request = self
            .agent
            .post(&self.url)
            .header("content-type", "application/x-ndjson");
        if let Some(t) = &self.token {
            request = request.header("authorization", &format!("Bearer {t}"));
        }
        request
            .send(&body[..])
            .map_err(|e| CliError::Io(format!("{}: {e}", self.url)))?;
        self.sent += (end - self.next) as u64;
        self.next = end;
        Ok(())
    }
}

/// The load generator: one copy of the plots rendered once, each repeat rewriting only
/// the time field; sent at a rate (or as fast as accepted) over one connection, or one
/// per station (`--connections`: radar i on connection i mod N, each on its own
/// thread), reporting what it sent. The service's error lines are counted. With
/// `--references-to` (one connection), the references go to the HTTP API as the plots
/// reach their times.
pub(super) fn stream_plots(
    scenario: &Scenario,
    output: &SimOutput,
    args: &SimulateArgs,
    to: &str,
) -> Result<(), CliError> {
    let addr = to
        .strip_prefix("tcp://")
        .ok_or_else(|| CliError::Io(format!("--to {to:?}: expected tcp://HOST:PORT")))?;
    let connections = args.connections.max(1);
    if connections > 1 && args.references_to.is_some() {
        return Err(CliError::Io(
            "--references-to interleaves the references with one stream: use --connections 1"
                .into(),
        ));
    }
    let (t_start, t_end) = scenario.span();
    let mut streams: Vec<Vec<(String, f64)>> = vec![Vec::new(); connections];
    for p in &output.plots {
        streams[p.radar.index() % connections]
            .push((p.to_json(&scenario.config.network), p.time_s));
    }
    let mut references = match &args.references_to {
        Some(url) => {
            let mut refs: Vec<_> = output.references.iter().collect();
            refs.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
            let lines = TimedLines::new(
                refs.into_iter()
                    .map(|r| (r.to_json(scenario.config.network.frame), r.time_s)),
            );
            Some(ReferenceFeed::new(url, args.token.clone(), lines)?)
        }
        None => None,
    };
    let stream = Stream {
        addr,
        token: args.token.as_deref(),
        repeat: args.repeat,
        span_s: t_end - t_start,
        rate: args.rate / connections as f64,
    };
    let start = Instant::now();
    let (sent, refused) = if connections == 1 {
        let lines = TimedLines::new(streams.pop().into_iter().flatten());
        stream.send(&lines, references.as_mut())?
    } else {
        let results: Vec<Result<(u64, usize), CliError>> = std::thread::scope(|scope| {
            let stream = &stream;
            let handles: Vec<_> = streams
                .into_iter()
                .map(|lines| {
                    let lines = TimedLines::new(lines.into_iter());
                    scope.spawn(move || stream.send(&lines, None))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(CliError::Io("a sender thread panicked".into())))
                })
                .collect()
        });
        let mut total = (0, 0);
        for r in results {
            let (sent, refused) = r?;
            total = (total.0 + sent, total.1 + refused);
        }
        total
    };
    let elapsed = start.elapsed().as_secs_f64();
    let references = references.map_or(String::new(), |r| {
        format!("; {} references to {}", r.sent, r.url)
    });
    eprintln!(
        "sent {sent} plots in {elapsed:.3} s over {connections} connection(s): {:.0} plots/s; {refused} refused{references}",
        sent as f64 / elapsed
    );
    Ok(())
}

/// One NDJSON connection of the load generator.
pub(super) struct Stream<'a> {
    addr: &'a str,
    token: Option<&'a str>,
    repeat: u32,
    /// Each repeat is shifted by this.
    span_s: f64,
    /// Plots per second on this connection (0: as fast as accepted).
    rate: f64,
}

impl Stream<'_> {
    /// Sends `lines` `repeat` times; what was sent, and the error lines received back.
    fn send(
        &self,
        lines: &TimedLines,
        mut references: Option<&mut ReferenceFeed>,
    ) -> Result<(u64, usize), CliError> {
        use std::io::BufRead;
        let io = |e: std::io::Error| CliError::Io(format!("{}: {e}", self.addr));
        let stream = std::net::TcpStream::connect(self.addr).map_err(io)?;
        let reader = stream.try_clone().map_err(io)?;
        let errors = std::thread::spawn(move || {
            std::io::BufReader::new(reader)
                .lines()
                .map_while(Result::ok)
                .count()
        });
        let mut writer = std::io::BufWriter::with_capacity(1 << 20, &stream);
        if let Some(token) = self.token {
            let hello = serde_json::json!({ "token": token });
            writeln!(writer, "{hello}").map_err(io)?;
        }
        let start = Instant::now();
        let mut sent = 0u64;
        for k in 0..self.repeat {
            let shift = f64::from(k) * self.span_s;
            if let Some(r) = references.as_deref_mut() {
                r.next = 0;
            }
            for chunk in lines.0.chunks(2000) {
                if self.rate > 0.0 {
                    let due = start + std::time::Duration::from_secs_f64(sent as f64 / self.rate);
                    if let Some(wait) = due.checked_duration_since(Instant::now()) {
                        std::thread::sleep(wait);
                    }
                }
                if let (Some(r), Some(last)) = (references.as_deref_mut(), chunk.last()) {
                    // What is written so far reaches the service first.
                    writer.flush().map_err(io)?;
                    r.until(last.1, shift)?;
                }
                TimedLines::write(chunk, shift, &mut writer).map_err(io)?;
                sent += chunk.len() as u64;
            }
            if let Some(r) = references.as_deref_mut() {
                r.until(f64::INFINITY, shift)?;
            }
        }
        writer.flush().map_err(io)?;
        drop(writer);
        stream.shutdown(std::net::Shutdown::Write).map_err(io)?;
        Ok((sent, errors.join().unwrap_or(0)))
    }
}

/// Sends the scenario as ASTERIX over UDP (CAT048 plots of radars with a `sac`/`sic`,
/// CAT021 references), stamped as if it ended now, paced at `rate` plots/s.
pub(super) fn stream_asterix(
    scenario: &Scenario,
    output: &SimOutput,
    to: &str,
    rate: f64,
) -> Result<(), CliError> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    // The stream ends now: a time of day ahead of the service's clock would be refused.
    let shift = now - scenario.span().1;
    let datagrams = crate::ingest::asterix::render::render(
        &scenario.config,
        &output.plots,
        &output.references,
        shift,
        1400,
    );
    let mut destination = asterix::Destination::connect(to)?;
    let start = Instant::now();
    let mut sent = 0usize;
    for d in &datagrams {
        if rate > 0.0 {
            let due = start + std::time::Duration::from_secs_f64(sent as f64 / rate);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        destination.send(&d.datagram)?;
        sent += d.plots;
    }
    destination.finish()?;
    eprintln!(
        "sent {sent} plots and {} references as ASTERIX in {} datagrams, {:.3} s",
        output.references.len(),
        datagrams.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Writes plots.ndjson, reference.ndjson and truth.json into `dir`, and config.toml for
/// a generated network.
pub fn write_output(scenario: &Scenario, output: &SimOutput, dir: &Path) -> Result<(), CliError> {
    let io = |e: std::io::Error| CliError::Io(format!("{}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(io)?;
    if let Some(config) = &scenario.generated_config {
        std::fs::write(dir.join("config.toml"), config).map_err(io)?;
    }
    let mut plots =
        std::io::BufWriter::new(std::fs::File::create(dir.join("plots.ndjson")).map_err(io)?);
    for p in &output.plots {
        writeln!(plots, "{}", p.to_json(&scenario.config.network)).map_err(io)?;
    }
    plots.flush().map_err(io)?;
    let mut refs =
        std::io::BufWriter::new(std::fs::File::create(dir.join("reference.ndjson")).map_err(io)?);
    for r in &output.references {
        writeln!(refs, "{}", r.to_json(scenario.config.network.frame)).map_err(io)?;
    }
    refs.flush().map_err(io)?;
    let truth =
        serde_json::to_string_pretty(&output.truth).map_err(|e| CliError::Io(e.to_string()))?;
    std::fs::write(dir.join("truth.json"), truth + "\n").map_err(io)
}
