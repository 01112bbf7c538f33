//! The command-line tools: `estimate` (offline registration of recorded plots) and
//! `simulate` (scenario → plots, references, truth), `serve` and `demo`, and the
//! ASTERIX tools in [`asterix`]. Output goes to stdout, progress to stderr when it is a
//! terminal.

pub mod asterix;
pub mod report;

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, ValueEnum};

use crate::alignment::Observations;
use crate::config::{Config, Mode};
use crate::domain::params::{Datum, Param};
use crate::domain::{Plot, ReferencePoint};
use crate::ingest::Parser;
use crate::ingest::duplicates::Duplicates;
use crate::ingest::parse::{FileError, read_ndjson};
use crate::registration::{NetworkSolution, RadarEstimate, initial_priors, register_network};
use crate::simulate::{ParamError, Scenario, SimOutput, Truth};

/// A command-line failure: what to print before exiting non-zero.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Input(#[from] FileError),
    #[error(transparent)]
    Simulation(#[from] crate::simulate::SimError),
    #[error(transparent)]
    Storage(#[from] crate::storage::StorageError),
    #[error("{0}")]
    Io(String),
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Format {
    Json,
    Table,
}

#[derive(Debug, Args)]
pub struct EstimateArgs {
    /// Network config (TOML); a scenario file works too.
    #[arg(long)]
    pub config: PathBuf,
    /// Plots, NDJSON.
    #[arg(long, required_unless_present = "asterix")]
    pub plots: Option<PathBuf>,
    /// A pcap/pcapng capture or raw file of ASTERIX (CAT048 plots, CAT021 references),
    /// radars found by their `sac`/`sic`.
    #[arg(long)]
    pub asterix: Option<PathBuf>,
    /// UTC date (YYYY-MM-DD) of a raw ASTERIX file's first record; captures carry their own.
    #[arg(long)]
    pub date: Option<String>,
    /// GPS/ADS-B reference positions, NDJSON.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Overrides network.mode.
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(["sequential", "joint"]))]
    pub mode: Option<String>,
    #[arg(long, value_enum, default_value = "json")]
    pub format: Format,
    /// The simulator's truth.json: adds each parameter's error and error/σ (table) or
    /// `against_truth` (JSON).
    #[arg(long)]
    pub truth: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario file (a config plus a `[simulation]` table).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Folder for plots.ndjson, reference.ndjson and truth.json (and, for a generated
    /// `[simulation.grid]` network, config.toml: the network to estimate with).
    #[arg(long, required_unless_present = "to")]
    pub out: Option<PathBuf>,
    /// Overrides simulation.seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Stream to a running service instead: `tcp://HOST:PORT` sends the plots as NDJSON,
    /// `udp://HOST:PORT` sends plots and references as ASTERIX CAT048 / CAT021 (radars
    /// need `sac`/`sic`; the flat frame needs `network.origin_*` for references).
    #[arg(long)]
    pub to: Option<String>,
    /// Plots per second when streaming (0: as fast as the service takes them).
    #[arg(long, default_value_t = 0.0)]
    pub rate: f64,
    /// Stream the scenario this many times, each copy shifted by its duration.
    #[arg(long, default_value_t = 1)]
    pub repeat: u32,
    /// With `--to tcp://…`: one connection per station, this many (radar i on
    /// connection i mod N), as a network of stations sends.
    #[arg(long, default_value_t = 1)]
    pub connections: usize,
    /// Station token, sent as the TCP handshake `{"token": …}` when the service has tokens
    /// (and as the bearer token of `--references-to`).
    #[arg(long)]
    pub token: Option<String>,
    /// With `--to tcp://…`: also send the scenario's GPS/ADS-B references, to the
    /// service's HTTP API at this address (`http://HOST:PORT`, `POST /api/v1/reference`),
    /// interleaved with the plots in time order, so that the master is calibrated.
    #[arg(long)]
    pub references_to: Option<String>,
}

/// Progress on stderr (indicatif), only when a person is watching: nothing at all when
/// stderr is a file or a pipe.
struct Progress {
    bar: indicatif::ProgressBar,
}

/// A spinner with the elapsed time and what is being done.
fn spinner_style() -> indicatif::ProgressStyle {
    indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner())
}

impl Progress {
    fn new() -> Progress {
        let bar = if std::io::stderr().is_terminal() {
            let bar = indicatif::ProgressBar::new_spinner();
            bar.set_style(spinner_style());
            bar.enable_steady_tick(std::time::Duration::from_millis(120));
            bar
        } else {
            indicatif::ProgressBar::hidden()
        };
        Progress { bar }
    }

    fn say(&self, what: &str) {
        self.bar.set_message(what.to_string());
    }

    /// Reading a file: a bar over its bytes, for the time it is read.
    fn reading(&self, path: &Path) -> impl FnOnce(std::fs::File) -> Box<dyn std::io::Read> {
        let bar = self.bar.clone();
        let name = path.display().to_string();
        move |file| {
            if bar.is_hidden() {
                return Box::new(file);
            }
            let size = file.metadata().map_or(0, |m| m.len());
            bar.set_length(size);
            bar.set_position(0);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] reading {msg} {bytes}/{total_bytes} ({bytes_per_sec}, {eta} left)",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar.set_message(name);
            Box::new(bar.wrap_read(file))
        }
    }

    /// Back to a message after a file.
    fn spin(&self, what: &str) {
        if !self.bar.is_hidden() {
            self.bar.set_style(spinner_style());
        }
        self.say(what);
    }

    fn done(&self) {
        self.bar.finish_and_clear();
    }
}

/// What an offline estimate found in its input files.
pub struct Solved {
    pub config: Config,
    pub solution: NetworkSolution,
    /// The engine's input, for what else is drawn from it (a report's residuals).
    pub observations: Observations,
    pub plots: usize,
    pub references: usize,
    /// Newest plot time of the input.
    pub data_time: Option<f64>,
}

/// Removes copies of plots and references already read (the same feed twice, or by two
/// paths), as the service does, and says how many: in time order, so that a copy is
/// found however far apart the files hold it.
fn drop_copies(config: &Config, plots: &mut Vec<Plot>, references: &mut Vec<ReferencePoint>) {
    plots.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    references.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    // In time order a copy is next to what it copies: a second of index is enough.
    let mut seen = Duplicates::new(1.0, usize::MAX);
    let mut copies = vec![0usize; config.radars.len()];
    plots.retain(|p| {
        seen.advance(Some(p.time_s));
        let copy = seen.plot(p);
        if copy && let Some(n) = copies.get_mut(p.radar.index()) {
            *n += 1;
        }
        !copy
    });
    let before = references.len();
    let mut seen = Duplicates::new(1.0, usize::MAX);
    references.retain(|r| {
        seen.advance(Some(r.time_s));
        !seen.reference(r)
    });
    let per_radar: Vec<String> = config
        .radars
        .iter()
        .zip(&copies)
        .filter(|(_, n)| **n > 0)
        .map(|(r, n)| format!("{} {n}", r.id))
        .collect();
    if !per_radar.is_empty() {
        eprintln!(
            "duplicates: copies of plots already read, used once: {}",
            per_radar.join(", ")
        );
    }
    if references.len() < before {
        eprintln!(
            "duplicates: {} copies of reference positions already read, used once",
            before - references.len()
        );
    }
}

/// Reads the input files of an estimate and registers them.
pub fn solve(args: &EstimateArgs) -> Result<Solved, CliError> {
    let progress = Progress::new();
    let config = Config::load(&args.config)?;
    let mode: Mode = match &args.mode {
        Some(m) => m.parse().map_err(CliError::Io)?,
        None => config.mode,
    };
    let parser = Parser::new(&config);
    let mut plots = Vec::new();
    let mut references = Vec::new();
    if let Some(path) = &args.plots {
        plots = read_ndjson(path, |l| parser.plot(l), progress.reading(path))?;
    }
    if let Some(path) = &args.asterix {
        progress.spin(&format!("decoding {}", path.display()));
        let capture = asterix::read_capture(path)?;
        let start = match &args.date {
            Some(d) => parse_date(d)?,
            None => 0.0,
        };
        let input = asterix::plots_from_capture(&config, &capture, start);
        // What was not used is always said, not only on a terminal.
        eprintln!("{}", input.report());
        plots.extend(input.plots);
        references.extend(input.references);
    }
    if let Some(path) = &args.reference {
        references.extend(read_ndjson(
            path,
            |l| parser.reference(l),
            progress.reading(path),
        )?);
    }
    if plots.is_empty() {
        return Err(CliError::Io(
            "nothing to register: no plot of a configured radar in the input (see above for what was not used)".into(),
        ));
    }
    drop_copies(&config, &mut plots, &mut references);
    let obs = Observations::collect(&config, &plots, &references, config.registration.window_s);
    progress.spin(&format!(
        "registering {} plots, {} reference positions ({mode:?})",
        plots.len(),
        references.len()
    ));
    let solution = register_network(&config, &obs, mode, None, &initial_priors(&config));
    progress.done();
    Ok(Solved {
        observations: obs,
        data_time: plots.iter().map(|p| p.time_s).reduce(f64::max),
        plots: plots.len(),
        references: references.len(),
        config,
        solution,
    })
}

pub fn estimate(args: &EstimateArgs, out: &mut impl Write) -> Result<(), CliError> {
    let truth = match &args.truth {
        Some(path) => Some(read_truth(path)?),
        None => None,
    };
    let Solved { solution, .. } = solve(args)?;
    // The table prints them itself.
    if matches!(args.format, Format::Json) {
        for w in &solution.warnings {
            eprintln!("warning: {w}");
        }
        for n in solution.integrity_notes() {
            eprintln!("integrity: {n}");
        }
    }
    let text = match args.format {
        Format::Json => {
            let mut json =
                serde_json::to_value(&solution).map_err(|e| CliError::Io(e.to_string()))?;
            if let (Some(truth), Some(object)) = (&truth, json.as_object_mut()) {
                object.insert("against_truth".into(), against_truth_json(&solution, truth));
            }
            serde_json::to_string_pretty(&json).map_err(|e| CliError::Io(e.to_string()))?
        }
        Format::Table => table(&solution, truth.as_ref()),
    };
    writeln!(out, "{text}").map_err(|e| CliError::Io(e.to_string()))
}

/// UNIX seconds of a UTC midnight given as YYYY-MM-DD.
fn parse_date(text: &str) -> Result<f64, CliError> {
    let bad = || CliError::Io(format!("--date {text:?}: expected YYYY-MM-DD"));
    let mut parts = text.split('-').map(|p| p.parse::<i64>().map_err(|_| bad()));
    let (y, m, d) = match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(y), Some(m), Some(d), None) => (y?, m?, d?),
        _ => return Err(bad()),
    };
    if !(1..=12).contains(&m) || !(1..=31).contains(&d) {
        return Err(bad());
    }
    // Days from the civil date (Howard Hinnant's algorithm).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    Ok((era * 146_097 + doe - 719_468) as f64 * 86_400.0)
}

/// The simulator's truth.json.
fn read_truth(path: &Path) -> Result<Truth, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::Io(format!("--truth {}: {e}", path.display())))?;
    serde_json::from_str(&text).map_err(|e| {
        CliError::Io(format!(
            "--truth {}: not a simulator truth.json: {e}",
            path.display()
        ))
    })
}

/// Each estimated parameter against the truth; only for an absolute estimate (a relative
/// one is against the master's unknown bias, so its error would mean nothing).
fn against_truth(solution: &NetworkSolution, truth: &Truth) -> Vec<(String, Option<ParamError>)> {
    solution
        .estimates
        .iter()
        .flat_map(|e| {
            let errors = truth.compare(e);
            let radar = e.radar.clone();
            match e.datum {
                Some(Datum::Absolute) if !errors.is_empty() => errors
                    .into_iter()
                    .map(|p| (radar.clone(), Some(p)))
                    .collect(),
                _ => vec![(radar, None)],
            }
        })
        .collect()
}

fn against_truth_json(solution: &NetworkSolution, truth: &Truth) -> serde_json::Value {
    let rows: Vec<serde_json::Value> = against_truth(solution, truth)
        .into_iter()
        .filter_map(|(radar, p)| {
            let p = p?;
            Some(serde_json::json!({
                "radar": radar,
                "parameter": p.param.name(),
                "estimate": p.estimate,
                "sigma": p.sigma,
                "truth": p.truth,
                "error": p.error(),
                "error_sigmas": p.normalized(),
            }))
        })
        .collect();
    serde_json::Value::Array(rows)
}

/// What the table's columns and words mean, printed under it.
const LEGEND: &str = "\
legend: value ± one standard deviation (edge units: m, degrees); pairs: inlier pairs used;
  rej: pairs rejected by the outlier gate (registration.gate_chi2); rms_m: residual RMS;
  chi2/dof: weighted residuals against the noise model (about 1 when it fits; accepted
  up to registration.max_chi2_per_dof); cond: condition number of the scaled normal
  matrix (accepted up to registration.max_condition); against: the radar (or GPS/ADS-B
  `reference`) each was registered against.
  status: accepted | ill_conditioned (the data cannot separate the parameters) |
  inconsistent (residuals too large for the noise: sigmas not to be trusted) |
  insufficient_data (too few pairs, or no registered neighbour) | held (the master's
  last calibration kept while references are missing) | uncalibrated (master without
  GPS/ADS-B: no values). datum: absolute (anchored on GPS/ADS-B) or relative (against
  the uncalibrated master's unknown bias). anchor: the radar calibrated on GPS/ADS-B
  the datum rests on, `with` the anchored neighbours it was calibrated with together,
  the links from it and how many such radars it rests on in all (every one of its part
  in joint mode).
";

/// A person's view of a solution, with the truth when it is known.
pub fn table(solution: &NetworkSolution, truth: Option<&Truth>) -> String {
    let mut s = format!(
        "{:<6} {:<10} {:<17} {:<9} {:>6} {:>5}  {:>18} {:>20} {:>16} {:>16} {:>9} {:>8} {:>9}\n",
        "radar",
        "against",
        "status",
        "datum",
        "pairs",
        "rej",
        "range_offset_m",
        "azimuth_offset_deg",
        "site_east_m",
        "site_north_m",
        "rms_m",
        "chi2/dof",
        "cond"
    );
    for e in &solution.estimates {
        s += &row(e);
        s.push('\n');
    }
    for w in &solution.warnings {
        s += &format!("warning: {w}\n");
    }
    for n in solution.integrity_notes() {
        s += &format!("integrity: {n}\n");
    }
    if let Some(master) = solution
        .estimates
        .iter()
        .find_map(|e| e.relative_to.as_ref())
    {
        s += &format!(
            "datum relative: radar {master} has no GPS/ADS-B calibration, so these values and sigmas are against its unknown bias, not against the truth\n"
        );
    }
    if let Some(truth) = truth {
        s += &format!(
            "\nagainst the truth\n{:<6} {:<20} {:>20} {:>14} {:>12} {:>8}\n",
            "radar", "parameter", "estimate ± σ", "truth", "error", "error/σ"
        );
        for (radar, p) in against_truth(solution, truth) {
            match p {
                Some(p) => {
                    let prec = p.param.precision();
                    s += &format!(
                        "{radar:<6} {:<20} {:>20} {:>14.prec$} {:>12.prec$} {:>8.2}\n",
                        p.param.name(),
                        format!("{:.prec$} ± {:.prec$}", p.estimate, p.sigma),
                        p.truth,
                        p.error(),
                        p.normalized(),
                    );
                }
                None => s += &format!("{radar:<6} (no absolute estimate to compare)\n"),
            }
        }
    }
    s += LEGEND;
    s
}

fn row(e: &RadarEstimate) -> String {
    let pm = |p: Param| match e.params.get(p).zip(e.sigma.get(p)) {
        Some((v, s)) => {
            let prec = p.precision();
            format!("{v:.prec$} ± {s:.prec$}")
        }
        None => "-".into(),
    };
    let opt = |v: Option<f64>, prec: usize| v.map_or("-".into(), |v| format!("{v:.prec$}"));
    let mut line = format!(
        "{:<6} {:<10} {:<17} {:<9} {:>6} {:>5}  {:>18} {:>20} {:>16} {:>16} {:>9} {:>8} {:>9}",
        e.radar,
        e.reference.as_deref().unwrap_or("-"),
        e.status.as_str(),
        e.datum.map_or("-", Datum::as_str),
        e.pairs,
        e.rejected_pairs,
        pm(Param::RangeOffset),
        pm(Param::AzimuthOffset),
        pm(Param::SiteEast),
        pm(Param::SiteNorth),
        opt(e.residual_rms_m, 1),
        opt(e.chi2_per_dof, 2),
        opt(e.condition, 0),
    );
    for p in [Param::RangeGain, Param::TimeOffset] {
        if e.parameters.contains(&p.name()) {
            line += &format!("  {}={}", p.name(), pm(p));
        }
    }
    if let Some(n) = e.noise {
        line += &format!(
            "  noise={:.1} m/{:.4}°",
            n.range_sigma_m, n.azimuth_sigma_deg
        );
    }
    if let Some(a) = e
        .association
        .filter(|a| a.gated_pairs > 0 || a.ambiguous_rejected > 0)
    {
        let total = (a.identity_pairs + a.gated_pairs).max(1);
        line += &format!(
            "  by_association={}/{} ({} ambiguous rejected)",
            a.gated_pairs, total, a.ambiguous_rejected
        );
    }
    match (&e.anchor, e.anchors) {
        (None, 0) => {}
        (None, n) => line += &format!("  anchors={n}"),
        (Some(a), n) => {
            line += &format!("  anchor={a}");
            if !e.anchor_neighbours.is_empty() {
                line += &format!(" with {}", e.anchor_neighbours.join(","));
            }
            let mut more = Vec::new();
            if let Some(l) = e.chain_links.filter(|&l| l > 0) {
                more.push(format!("{l} link{}", if l == 1 { "" } else { "s" }));
            }
            if n > 1 {
                more.push(format!("{n} anchors"));
            }
            if !more.is_empty() {
                line += &format!(" ({})", more.join(", "));
            }
        }
    }
    line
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
struct TimedLines(Vec<(String, f64, String)>);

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
struct ReferenceFeed {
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
fn stream_plots(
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
        streams[p.radar.index() % connections].push((p.to_json(&scenario.config), p.time_s));
    }
    let mut references = match &args.references_to {
        Some(url) => {
            let mut refs: Vec<_> = output.references.iter().collect();
            refs.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
            let lines = TimedLines::new(
                refs.into_iter()
                    .map(|r| (r.to_json(scenario.config.frame), r.time_s)),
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
struct Stream<'a> {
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
fn stream_asterix(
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
        writeln!(plots, "{}", p.to_json(&scenario.config)).map_err(io)?;
    }
    plots.flush().map_err(io)?;
    let mut refs =
        std::io::BufWriter::new(std::fs::File::create(dir.join("reference.ndjson")).map_err(io)?);
    for r in &output.references {
        writeln!(refs, "{}", r.to_json(scenario.config.frame)).map_err(io)?;
    }
    refs.flush().map_err(io)?;
    let truth =
        serde_json::to_string_pretty(&output.truth).map_err(|e| CliError::Io(e.to_string()))?;
    std::fs::write(dir.join("truth.json"), truth + "\n").map_err(io)
}

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Config file; every key can be overridden by GRIDLOCK_SECTION__KEY.
    #[arg(long, default_value = "config/default.toml")]
    pub config: PathBuf,
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Data seconds per wall-clock second.
    #[arg(long, default_value_t = 30.0)]
    pub speed: f64,
    /// Data seconds to stream (at most the scenario's length).
    #[arg(long, default_value_t = 1500.0)]
    pub duration: f64,
    /// HTTP address of the demo service (dashboard and API).
    #[arg(long, default_value = "127.0.0.1:0")]
    pub http: String,
    /// Keep serving after the stream ends, until Ctrl-C.
    #[arg(long)]
    pub linger: bool,
}

/// Waits for SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}

pub async fn serve(args: &ServeArgs) -> Result<(), CliError> {
    let config = Config::load(&args.config)?;
    if let Some(e) = config.flat_frame_error() {
        tracing::warn!("{e}");
    }
    // SIGHUP is caught before anything listens: a reload sent as soon as the service
    // answers must not meet the default action (terminate).
    #[cfg(unix)]
    let mut hangup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup())
        .map_err(|e| CliError::Io(e.to_string()))?;
    let listeners = crate::runtime::Listeners::bind(&config)
        .await
        .map_err(|e| CliError::Io(format!("cannot bind: {e}")))?;
    let running = crate::runtime::start(config, listeners, Some(args.config.clone()))
        .await
        .map_err(|e| CliError::Io(e.to_string()))?;
    let stop = shutdown_signal();
    tokio::pin!(stop);
    loop {
        #[cfg(unix)]
        let reload = hangup.recv();
        #[cfg(not(unix))]
        let reload = std::future::pending::<Option<()>>();
        tokio::select! {
            _ = &mut stop => break,
            _ = reload => {
                // A bad file leaves the running configuration in force.
                if let Err(e) = running.reloader.reload_file(Some("SIGHUP")) {
                    tracing::error!(error = %e, "SIGHUP: configuration not reloaded");
                }
            }
        }
    }
    tracing::info!("shutting down");
    running.stop().await;
    Ok(())
}

/// Prints a line, ignoring a closed stdout (a demo piped into `head` must not panic).
macro_rules! say {
    ($($arg:tt)*) => {{
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

/// The five-radar scenario, embedded so the demo needs no files.
const DEMO_SCENARIO: &str = include_str!("../../config/scenarios/five-radar.toml");

pub async fn demo(args: &DemoArgs) -> Result<(), CliError> {
    use tokio::io::AsyncWriteExt;
    let mut scenario = Scenario::parse(DEMO_SCENARIO, "five-radar (embedded)", None)?;
    let dir = std::env::temp_dir().join(format!("gridlock-demo-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| CliError::Io(e.to_string()))?;
    let db = dir.join("gridlock.db");
    let mut config = scenario.config.clone();
    config.server.http = args.http.clone();
    config.server.tcp = "127.0.0.1:0".into();
    config.server.database = format!("sqlite://{}", db.display());
    config.registration.interval_s = 2.0;
    scenario.config = config.clone();
    let output = scenario.run();
    let listeners = crate::runtime::Listeners::bind(&config)
        .await
        .map_err(|e| CliError::Io(e.to_string()))?;
    let running = crate::runtime::start(config.clone(), listeners, None)
        .await
        .map_err(|e| CliError::Io(e.to_string()))?;
    say!(
        "gridlock demo: five radars (A master, GPS-calibrated; E chained), {} plots",
        output.plots.len()
    );
    say!("  dashboard: http://{}/", running.http_addr);
    say!(
        "  API:      http://{}/api/v1/biases   (also /radars /tracks /quality /runs /metrics)",
        running.http_addr
    );
    say!("  plots:    NDJSON over tcp://{}", running.tcp_addr);
    say!("  database: {}", db.display());
    say!(
        "  streaming {:.0} s of data at {}x; Ctrl-C to stop\n",
        args.duration,
        args.speed
    );

    let mut stream = tokio::net::TcpStream::connect(running.tcp_addr)
        .await
        .map_err(|e| CliError::Io(e.to_string()))?;
    let t0 = output.plots.first().map_or(0.0, |p| p.time_s);
    let wall0 = tokio::time::Instant::now();
    let mut refs = output.references.iter().peekable();
    let mut next_table = 10.0;
    let stop = shutdown_signal();
    tokio::pin!(stop);
    let mut interrupted = false;
    for chunk in output
        .plots
        .iter()
        .take_while(|p| p.time_s - t0 <= args.duration)
        .collect::<Vec<_>>()
        .chunks(64)
    {
        let data_t = chunk[0].time_s - t0;
        let due = wall0 + std::time::Duration::from_secs_f64(data_t / args.speed.max(0.01));
        tokio::select! {
            _ = tokio::time::sleep_until(due) => {},
            _ = &mut stop => {
                interrupted = true;
                break;
            }
        }
        let mut text = String::new();
        for p in chunk {
            text += &p.to_json(&config);
            text.push('\n');
        }
        stream
            .write_all(text.as_bytes())
            .await
            .map_err(|e| CliError::Io(e.to_string()))?;
        // GPS/ADS-B references go straight to the ingest queue (in-process).
        let mut batch = Vec::new();
        while let Some(r) = refs.next_if(|r| r.time_s <= chunk[chunk.len() - 1].time_s) {
            batch.push(r.clone());
        }
        if !batch.is_empty() {
            running
                .sink
                .submit(crate::ingest::Batch::References(batch))
                .await;
        }
        if wall0.elapsed().as_secs_f64() >= next_table {
            next_table += 10.0;
            say!("{}", demo_table(&running, &output.truth, data_t).await);
        }
    }
    drop(stream);
    // The final run sees everything that was streamed (bounded wait: the consumer is fast).
    let streamed = output
        .plots
        .iter()
        .take_while(|p| p.time_s - t0 <= args.duration)
        .count() as u64;
    for _ in 0..500 {
        let received = running.plots_accepted();
        let queued = running.sink.queue_depth();
        if interrupted || (received >= streamed && queued == 0) {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    if let Err(e) = running
        .runs
        .run(crate::storage::Trigger::Manual, Some("demo".into()))
        .await
    {
        eprintln!("final run failed: {e}");
    }
    say!(
        "{}",
        demo_table(
            &running,
            &output.truth,
            output
                .plots
                .get((streamed as usize).saturating_sub(1))
                .map_or(0.0, |p| p.time_s - t0)
        )
        .await
    );
    if args.linger && !interrupted {
        say!(
            "stream finished; still serving http://{}/ until Ctrl-C",
            running.http_addr
        );
        stop.await;
    }
    running.stop().await;
    say!("done; the database stays at {}", db.display());
    Ok(())
}

async fn demo_table(
    running: &crate::runtime::Running,
    truth: &crate::simulate::Truth,
    data_t: f64,
) -> String {
    let estimates = running.runs.estimates();
    let config = running.sink.config();
    let mut s = format!(
        "data time +{data_t:.0} s\n  {:<6} {:<10} {:<17} {:<9} {:>22} {:>7} {:>22} {:>7} {:>12}\n",
        "radar",
        "against",
        "status",
        "datum",
        "range_offset_m",
        "truth",
        "azimuth_offset_deg",
        "truth",
        "worst err/σ"
    );
    for (i, r) in config.indexed_radars() {
        let t = truth.radars.get(&r.id).copied().unwrap_or_default();
        let Some(e) = estimates.latest(i) else {
            s += &format!("  {:<6} (no run yet)\n", r.id);
            continue;
        };
        // A value without a positive sigma shows as inf, never as a good fit.
        let worst = Param::ALL
            .into_iter()
            .filter_map(|p| {
                e.params.get(p).map(|estimate| ParamError {
                    param: p,
                    truth: t.get(p),
                    estimate,
                    sigma: e.sigma.get(p).unwrap_or(0.0),
                })
            })
            .map(|d| d.normalized().abs())
            .fold(0.0, f64::max);
        let cell =
            |v: Option<f64>, prec: usize| v.map_or_else(|| "-".into(), |v| format!("{v:.prec$}"));
        s += &format!(
            "  {:<6} {:<10} {:<17} {:<9} {:>12} ± {:>7} {:>7.1} {:>12} ± {:>7} {:>7.3} {:>12.1}\n",
            r.id,
            e.reference.as_deref().unwrap_or("-"),
            e.status.as_str(),
            e.datum.map_or("-", Datum::as_str),
            cell(e.params.range_offset_m, 1),
            cell(e.sigma.range_offset_m, 1),
            t.range_offset_m,
            cell(e.params.azimuth_offset_deg, 4),
            cell(e.sigma.azimuth_offset_deg, 4),
            t.azimuth_offset_deg,
            worst,
        );
    }
    if let Ok(q) = running
        .pipeline
        .quality(config, running.sink.corrections())
        .await
        && let (Some(raw), Some(corrected)) = (q.raw_median_m, q.corrected_median_m)
    {
        s += &format!(
            "  target splitting (median distance between radars' pictures of one target): raw {raw:.0} m, corrected {corrected:.0} m\n"
        );
    }
    s
}

pub fn print_openapi() -> Result<(), CliError> {
    let doc = serde_json::to_string_pretty(crate::api::openapi())
        .map_err(|e| CliError::Io(e.to_string()))?;
    writeln!(std::io::stdout(), "{doc}").map_err(|e| CliError::Io(e.to_string()))
}
