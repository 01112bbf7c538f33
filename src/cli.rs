//! The command-line tools: `estimate` (offline registration of recorded plots) and
//! `simulate` (scenario → plots, references, truth). Output goes to stdout, progress to
//! stderr when it is a terminal.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, ValueEnum};

use crate::alignment::ObservationsBuilder;
use crate::config::{Config, Mode};
use crate::ingest::Parser;
use crate::ingest::parse::{FileError, read_ndjson};
use crate::registration::params::Param;
use crate::registration::{NetworkSolution, RadarEstimate, register};
use crate::simulate::{Scenario, SimOutput};

/// A command-line failure: what to print before exiting non-zero.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Input(#[from] FileError),
    #[error(transparent)]
    Simulation(#[from] crate::simulate::SimError),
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
    #[arg(long)]
    pub plots: PathBuf,
    /// GPS/ADS-B reference positions, NDJSON.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Overrides network.mode.
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(["sequential", "joint"]))]
    pub mode: Option<String>,
    #[arg(long, value_enum, default_value = "json")]
    pub format: Format,
}

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario file (a config plus a [simulation] table).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Folder for plots.ndjson, reference.ndjson and truth.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Overrides simulation.seed.
    #[arg(long)]
    pub seed: Option<u64>,
}

/// Progress lines on stderr, only when a person is watching.
struct Progress {
    on: bool,
    start: Instant,
}

impl Progress {
    fn new() -> Progress {
        Progress {
            on: std::io::stderr().is_terminal(),
            start: Instant::now(),
        }
    }

    fn say(&self, what: &str) {
        if self.on {
            eprintln!("[{:>6.2} s] {what}", self.start.elapsed().as_secs_f64());
        }
    }
}

pub fn estimate(args: &EstimateArgs, out: &mut impl Write) -> Result<(), CliError> {
    let progress = Progress::new();
    let config = Config::load(&args.config)?;
    let mode: Mode = match &args.mode {
        Some(m) => m.parse().map_err(CliError::Io)?,
        None => config.mode,
    };
    let parser = Parser::new(&config);
    progress.say(&format!("reading {}", args.plots.display()));
    let plots = read_ndjson(&args.plots, |l| parser.plot(l))?;
    let references = match &args.reference {
        Some(p) => {
            progress.say(&format!("reading {}", p.display()));
            read_ndjson(p, |l| parser.reference(l))?
        }
        None => Vec::new(),
    };
    let mut builder = ObservationsBuilder::new(config.radars.len());
    plots.iter().for_each(|p| builder.plot(p));
    references.iter().for_each(|r| builder.reference(r));
    let obs = builder.finish(config.registration.window_s);
    progress.say(&format!(
        "registering {} plots, {} reference positions ({mode:?})",
        plots.len(),
        references.len()
    ));
    let solution = register(&config, &obs, mode);
    progress.say("done");
    let text = match args.format {
        Format::Json => {
            serde_json::to_string_pretty(&solution).map_err(|e| CliError::Io(e.to_string()))?
        }
        Format::Table => table(&solution),
    };
    writeln!(out, "{text}").map_err(|e| CliError::Io(e.to_string()))
}

/// A person's view of a solution.
pub fn table(solution: &NetworkSolution) -> String {
    let mut s = format!(
        "{:<6} {:<10} {:<17} {:>6} {:>5}  {:>18} {:>20} {:>16} {:>16} {:>9} {:>8} {:>9}\n",
        "radar",
        "against",
        "status",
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
    s
}

fn row(e: &RadarEstimate) -> String {
    let pm = |p: Param, prec: usize| {
        if e.parameters.contains(&p.name()) {
            format!("{:.*} ± {:.*}", prec, e.params.get(p), prec, e.sigma.get(p))
        } else {
            "-".into()
        }
    };
    let opt = |v: Option<f64>, prec: usize| v.map_or("-".into(), |v| format!("{v:.prec$}"));
    let mut line = format!(
        "{:<6} {:<10} {:<17} {:>6} {:>5}  {:>18} {:>20} {:>16} {:>16} {:>9} {:>8} {:>9}",
        e.radar,
        e.reference.as_deref().unwrap_or("(frame)"),
        e.status.as_str(),
        e.pairs,
        e.rejected_pairs,
        pm(Param::RangeOffset, 1),
        pm(Param::AzimuthOffset, 4),
        pm(Param::SiteEast, 1),
        pm(Param::SiteNorth, 1),
        opt(e.residual_rms_m, 1),
        opt(e.chi2_per_dof, 2),
        opt(e.condition, 0),
    );
    for (p, prec) in [(Param::RangeGain, 6), (Param::TimeOffset, 3)] {
        if e.parameters.contains(&p.name()) {
            line += &format!("  {}={}", p.name(), pm(p, prec));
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
    progress.say(&format!("writing {} plots", output.plots.len()));
    write_output(&scenario, &output, &args.out)?;
    Ok(output)
}

/// Writes plots.ndjson, reference.ndjson and truth.json into `dir`.
pub fn write_output(scenario: &Scenario, output: &SimOutput, dir: &Path) -> Result<(), CliError> {
    let io = |e: std::io::Error| CliError::Io(format!("{}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(io)?;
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
