//! `gridlock estimate`: recorded plots and references (NDJSON or ASTERIX) registered
//! offline, the result as a table or JSON.

use std::io::Write;
use std::path::PathBuf;

use clap::{Args, ValueEnum};

use crate::alignment::Observations;
use crate::config::{Config, Mode};
use crate::domain::{Plot, ReferencePoint};
use crate::ingest::Parser;
use crate::ingest::duplicates::Duplicates;
use crate::ingest::parse::read_ndjson;
use crate::registration::{NetworkSolution, initial_priors, register_network};

use super::progress::Progress;
use super::summary::{against_truth_json, read_truth, table};
use super::{CliError, asterix};

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum Format {
    Json,
    Table,
}

#[derive(Debug, Args)]
pub struct EstimateArgs {
    /// Network config (TOML); a scenario file works too.
    #[arg(long)]
    pub(crate) config: PathBuf,
    /// Plots, NDJSON.
    #[arg(long, required_unless_present = "asterix")]
    pub(crate) plots: Option<PathBuf>,
    /// A pcap/pcapng capture or raw file of ASTERIX (CAT048 plots, CAT021 references),
    /// radars found by their `sac`/`sic`.
    #[arg(long)]
    pub(crate) asterix: Option<PathBuf>,
    /// UTC date (YYYY-MM-DD) of a raw ASTERIX file's first record; captures carry their own.
    #[arg(long)]
    pub(crate) date: Option<String>,
    /// GPS/ADS-B reference positions, NDJSON.
    #[arg(long)]
    pub(crate) reference: Option<PathBuf>,
    /// Overrides network.mode.
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(["sequential", "joint"]))]
    pub(crate) mode: Option<String>,
    #[arg(long, value_enum, default_value = "json")]
    pub(crate) format: Format,
    /// The simulator's truth.json: adds each parameter's error and error/σ (table) or
    /// `against_truth` (JSON).
    #[arg(long)]
    pub(crate) truth: Option<PathBuf>,
}

/// What an offline estimate found in its input files.
pub struct Solved {
    pub(crate) solution: NetworkSolution,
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
pub(super) fn drop_copies(
    config: &Config,
    plots: &mut Vec<Plot>,
    references: &mut Vec<ReferencePoint>,
) {
    plots.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    references.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    // In time order a copy is next to what it copies: a second of index is enough.
    let mut seen = Duplicates::new(1.0, usize::MAX);
    let mut copies = vec![0usize; config.network.radars.len()];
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
        .network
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
pub(crate) fn solve(args: &EstimateArgs) -> Result<Solved, CliError> {
    let progress = Progress::new();
    let config = Config::load(&args.config)?;
    let mode: Mode = match &args.mode {
        Some(m) => m.parse().map_err(CliError::Io)?,
        None => config.network.mode,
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
    let obs = Observations::collect(
        &config.network,
        &plots,
        &references,
        config.network.registration.window_s,
    );
    progress.spin(&format!(
        "registering {} plots, {} reference positions ({mode:?})",
        plots.len(),
        references.len()
    ));
    // The observations hold what registration needs: the parsed input goes before it runs.
    let data_time = plots.iter().map(|p| p.time_s).reduce(f64::max);
    let (plot_count, reference_count) = (plots.len(), references.len());
    drop((plots, references));
    let solution = register_network(
        &config.network,
        &obs,
        mode,
        None,
        &initial_priors(&config.network),
    );
    progress.done();
    Ok(Solved {
        observations: obs,
        data_time,
        plots: plot_count,
        references: reference_count,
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

/// UNIX seconds of a UTC midnight given as YYYY-MM-DD (a real calendar day: humantime's
/// RFC 3339 parser checks the month's length and leap years).
pub(super) fn parse_date(text: &str) -> Result<f64, CliError> {
    let bad = || CliError::Io(format!("--date {text:?}: expected YYYY-MM-DD, a real day"));
    let midnight = humantime::parse_rfc3339(&format!("{text}T00:00:00Z")).map_err(|_| bad())?;
    let since = midnight
        .duration_since(std::time::UNIX_EPOCH)
        .map_err(|_| bad())?;
    Ok(since.as_secs_f64())
}

#[cfg(test)]
mod tests {
    use super::parse_date;

    #[test]
    fn dates_are_real_calendar_days() {
        assert_eq!(parse_date("2026-12-24").unwrap(), 1_798_070_400.0);
        assert_eq!(parse_date("2024-02-29").unwrap(), 1_709_164_800.0);
        for bad in [
            "2023-02-29",
            "2026-02-31",
            "2026-13-01",
            "2026-12-24x",
            "24-12-2026",
            "",
        ] {
            assert!(parse_date(bad).is_err(), "{bad} accepted");
        }
    }
}
