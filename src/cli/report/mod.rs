//! `gridlock report`: one self-contained HTML file for surveillance engineers, from a
//! service's database or from an offline estimate: the network map and registration
//! graph, each radar's estimates with sigmas and datum, their history with ±σ bands, the
//! split distance raw and corrected over the runs, and the pairs, rejections and
//! conditioning of every link. Figures drawn with plotters (SVG, inline); no external
//! asset, no script.

mod charts;
mod page;
mod reported;

use std::path::PathBuf;

use clap::Args;

use super::{CliError, EstimateArgs, Format, Solved, solve};
use crate::asterix::{Event, Message};
use crate::config::Config;
use crate::ingest::asterix::{Reported, StationStatus};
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
    /// Another system's recorded CAT063 (a pcap/pcapng capture or raw ASTERIX file, an
    /// operational tracker's, say): its biases shown beside gridlock's.
    #[arg(long)]
    pub(crate) cat063: Option<PathBuf>,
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
    /// Per radar (config order): other systems' latest CAT063 of it (`--cat063`).
    pub(super) reported: Vec<Vec<Reported>>,
}

pub async fn report(args: &ReportArgs) -> Result<(), CliError> {
    let config = Config::load(&args.config)?;
    let mut contents = match (&args.database, &args.plots) {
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
                reported: Vec::new(),
            }
        }
        (None, None) => return Err(CliError::Io("--database or --plots is needed".into())),
    };
    if let Some(path) = &args.cat063 {
        contents.reported = reported(&config, path)?;
    }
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
        reported: Vec::new(),
    })
}

/// Per radar, the latest CAT063 of each sending system in a recording, named by its
/// I063/050 SAC/SIC (records of radars not configured are left out, counted on stderr).
fn reported(config: &Config, path: &std::path::Path) -> Result<Vec<Vec<Reported>>, CliError> {
    let capture = super::asterix::read_capture(path)?;
    let mut stations = vec![StationStatus::default(); config.network.radars.len()];
    let mut unknown = 0;
    for d in &capture.datagrams {
        crate::asterix::decode(&d.payload, |e| {
            let Event::Record {
                message: Message::SensorStatus(s),
                ..
            } = e
            else {
                return;
            };
            let radar = config
                .network
                .radars
                .iter()
                .position(|r| r.sac_sic == Some(s.sensor));
            let Some(r) = radar else {
                unknown += 1;
                return;
            };
            let time_s = s
                .time_of_day_s
                .zip(d.time_s)
                .map(|(tod, at)| crate::asterix::resolve_time_of_day(tod, at));
            stations[r].report(&s, time_s);
        });
    }
    if unknown > 0 {
        eprintln!(
            "{}: {unknown} CAT063 records of radars not configured, left out",
            path.display()
        );
    }
    Ok(stations.into_iter().map(|s| s.reported).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::asterix::cat063::{self, Connection, RangeBias, SensorStatus};
    use crate::config::fixture::{TestRadar, network_toml};

    /// A recording of another system's CAT063: each record found by its radar, the
    /// latest of each system kept, and the table made of it beside the estimate.
    #[test]
    fn a_recorded_cat063_is_read_by_radar_and_shown_beside_the_estimate() {
        let radars = [
            TestRadar {
                id: "A",
                extra: "sac = 25\nsic = 1",
            },
            TestRadar {
                id: "B",
                extra: "sac = 25\nsic = 2",
            },
        ];
        let config = Config::from_toml(&network_toml(&radars, "", "")).unwrap();
        let status = |sic: u8, bias_m: f64| SensorStatus {
            system: (7, 9),
            service: Some(1),
            time_of_day_s: Some(3600.0),
            sensor: (25, sic),
            connection: Some(Connection::Operational),
            time_bias_s: None,
            ssr_range: Some(RangeBias { gain: 0.0, bias_m }),
            ssr_azimuth_bias_deg: Some(0.1),
            psr_range: None,
            psr_azimuth_bias_deg: None,
            psr_elevation_bias_deg: None,
        };
        let mut records = Vec::new();
        // B twice (the later one kept), a radar not configured once.
        for s in [status(2, 100.0), status(2, 185.2), status(3, 1.0)] {
            cat063::encode(&s, &mut records);
        }
        let mut raw = Vec::new();
        crate::asterix::write_block(cat063::CATEGORY, &records, &mut raw);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tracker.ast");
        std::fs::write(&path, &raw).unwrap();
        let reported = reported(&config, &path).unwrap();
        assert_eq!(reported.len(), 2);
        assert!(reported[0].is_empty());
        assert_eq!(reported[1].len(), 1);
        let kept = reported[1][0].message.ssr_range.unwrap().bias_m;
        assert!(
            (kept - 185.2).abs() <= cat063::RANGE_BIAS_LSB_M / 2.0,
            "{kept}"
        );

        let mut estimate = crate::storage::tests::example_estimate();
        estimate.radar = "B".into();
        estimate.status = crate::registration::Status::Accepted;
        let stored = StoredEstimate {
            run_id: 1,
            estimated_at: "2026-12-25T00:00:00.000Z".into(),
            estimate,
        };
        let latest = [None, Some(&stored)];
        let html = reported::reported_section(&config, &latest, &reported).into_string();
        assert!(
            html.contains("Other systems' CAT063") && html.contains("7/9"),
            "{html}"
        );
        let nm = stored.estimate.params.range_offset_m.unwrap() / 1852.0;
        let expected = format!("(Δ {:+.4},", kept / 1852.0 - nm);
        assert!(html.contains(&expected), "{expected} in {html}");
        assert!(
            reported::reported_section(&config, &latest, &[vec![], vec![]])
                .into_string()
                .is_empty()
        );
    }
}
