//! `gridlock report`: one self-contained HTML file for surveillance engineers, from a
//! service's database or from an offline estimate: the network map and registration
//! graph, each radar's estimates with sigmas and datum, their history with ±σ bands, the
//! split distance raw and corrected over the runs, and the pairs, rejections and
//! conditioning of every link. Figures drawn with plotters (SVG, inline); no external
//! asset, no script.

mod charts;
mod page;

use std::path::PathBuf;

use clap::Args;

use super::{CliError, EstimateArgs, Format, Solved, solve};
use crate::config::Config;
use crate::storage::{
    Reader, RunInput, RunRecord, Store, StoredEstimate, StoredRun, Trigger, redact,
};

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The network config (sites, names): the service's own file.
    #[arg(long)]
    pub(crate) config: PathBuf,
    /// A service's database (`sqlite://PATH` or `postgres://…`): its runs and history.
    #[arg(long, required_unless_present = "plots", conflicts_with = "plots")]
    pub(crate) database: Option<String>,
    /// Or an offline estimate of recorded plots (NDJSON) ...
    #[arg(long)]
    pub(crate) plots: Option<PathBuf>,
    /// ... with GPS/ADS-B references (NDJSON).
    #[arg(long, requires = "plots")]
    pub(crate) reference: Option<PathBuf>,
    /// Newest runs to include.
    #[arg(long, default_value_t = 200)]
    pub(crate) runs: i64,
    /// The HTML file to write.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Also print it to this PDF file, with headless Chromium (Debian's `chromium`).
    #[arg(long)]
    pub(crate) pdf: Option<PathBuf>,
    /// The Chromium binary for `--pdf`.
    #[arg(long, default_value = "chromium", requires = "pdf")]
    pub(crate) chromium: PathBuf,
}

/// What the report shows, read from a database.
pub(super) struct Contents {
    pub(super) source: String,
    pub(super) runs: Vec<RunRecord>,
    /// Per radar (config order): its estimates, newest first.
    pub(super) history: Vec<Vec<StoredEstimate>>,
}

pub async fn report(args: &ReportArgs) -> Result<(), CliError> {
    let config = Config::load(&args.config)?;
    let contents = match (&args.database, &args.plots) {
        (Some(url), _) => {
            let store = Store::open(url, "report").await?;
            let c = read(&store.reader(), &config, args.runs, redact(url)).await;
            store.close().await;
            c?
        }
        (None, Some(plots)) => {
            // The offline estimate as one stored run: one path for both sources.
            let estimate = EstimateArgs {
                config: args.config.clone(),
                plots: Some(plots.clone()),
                asterix: None,
                date: None,
                reference: args.reference.clone(),
                mode: None,
                format: Format::Json,
                truth: None,
            };
            let Solved {
                mut solution,
                observations,
                plots: n_plots,
                references,
                data_time,
                ..
            } = solve(&estimate)?;
            crate::registration::attach_residuals(&config.network, &observations, &mut solution);
            let now = std::time::SystemTime::now();
            let run = StoredRun::unstored(
                &RunInput {
                    started: now,
                    finished: now,
                    trigger: Trigger::Manual,
                    plots: n_plots,
                    reference_points: references,
                    data_time,
                    split: None,
                    solution: &solution,
                    changes: &[],
                },
                1,
            )?;
            Contents {
                source: format!("offline estimate of {}", plots.display()),
                runs: vec![run.record],
                history: run.estimates.into_iter().map(|e| vec![e]).collect(),
            }
        }
        (None, None) => return Err(CliError::Io("--database or --plots is needed".into())),
    };
    let html = page::render(&config, &contents)?;
    std::fs::write(&args.out, html)
        .map_err(|e| CliError::Io(format!("{}: {e}", args.out.display())))?;
    eprintln!(
        "report of {} runs written to {}",
        contents.runs.len(),
        args.out.display()
    );
    if let Some(pdf) = &args.pdf {
        print_pdf(&args.chromium, &args.out, pdf)?;
        eprintln!("and printed to {}", pdf.display());
    }
    Ok(())
}

/// A fresh path in the temporary directory, for this process only.
fn temp_path(what: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_nanos();
    std::env::temp_dir().join(format!(
        "gridlock-report-{}-{nanos}.{what}",
        std::process::id()
    ))
}

/// Prints the HTML report to PDF with headless Chromium: the report is plain HTML and
/// SVG, which the browser lays out and prints as the page shows.
fn print_pdf(
    chromium: &std::path::Path,
    html: &std::path::Path,
    pdf: &std::path::Path,
) -> Result<(), CliError> {
    let fail = |why: String| CliError::Io(format!("--pdf: {} ({why})", chromium.display()));
    let html = std::fs::canonicalize(html).map_err(|e| fail(e.to_string()))?;
    let profile = temp_path("chromium");
    let out = std::process::Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--no-pdf-header-footer",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--print-to-pdf={}", pdf.display()))
        .arg(format!("file://{}", html.display()))
        .output()
        .map_err(|e| fail(format!("{e}; install Chromium or name it with --chromium")));
    let _ = std::fs::remove_dir_all(&profile);
    let out = out?;
    let written = std::fs::metadata(pdf).map(|m| m.len() > 0).unwrap_or(false);
    if !out.status.success() || !written {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let last = stderr.lines().last().unwrap_or("no output");
        return Err(fail(format!("{}: {last}", out.status)));
    }
    Ok(())
}

async fn read(
    reader: &Reader,
    config: &Config,
    runs: i64,
    source: String,
) -> Result<Contents, CliError> {
    let runs = reader.runs(runs.clamp(1, 10_000)).await?;
    let oldest = runs.last().map_or(i64::MAX, |r| r.run_id);
    let mut history = Vec::new();
    for r in &config.network.radars {
        let mut h = reader.history(&r.id, runs.len() as i64).await?;
        h.retain(|e| e.run_id >= oldest);
        history.push(h);
    }
    Ok(Contents {
        source,
        runs,
        history,
    })
}
