//! `gridlock report`: one self-contained HTML file for surveillance engineers, from a
//! service's database or from an offline estimate: the network map and registration
//! graph, each radar's estimates with sigmas and datum, their history with ±σ bands, the
//! split distance raw and corrected over the runs, and the pairs, rejections and
//! conditioning of every link. Figures drawn with plotters (SVG, inline); no external
//! asset, no script.

mod charts;

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;

use charts::{history_chart, network_map, residual_histogram, split_chart};

use super::{CliError, EstimateArgs, Format, Solved, solve};
use crate::config::Config;
use crate::domain::params::{Datum, Param};
use crate::registration::integrity::{
    DRIFT_MIN_S_PER_H, DRIFT_Z, MAX_GATED_SHARE, PROTECTION_FAULT_FREE, PROTECTION_MISSED,
    ProtectionState, ReferenceIntegrity,
};
use crate::registration::{RadarEstimate, ResidualSummary};
use crate::storage::{
    Reader, RunInput, RunRecord, Store, StoredEstimate, StoredRun, Trigger, redact,
};

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The network config (sites, names): the service's own file.
    #[arg(long)]
    pub config: PathBuf,
    /// A service's database (`sqlite://PATH` or `postgres://…`): its runs and history.
    #[arg(long, required_unless_present = "plots", conflicts_with = "plots")]
    pub database: Option<String>,
    /// Or an offline estimate of recorded plots (NDJSON) ...
    #[arg(long)]
    pub plots: Option<PathBuf>,
    /// ... with GPS/ADS-B references (NDJSON).
    #[arg(long, requires = "plots")]
    pub reference: Option<PathBuf>,
    /// Newest runs to include.
    #[arg(long, default_value_t = 200)]
    pub runs: i64,
    /// The HTML file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Also print it to this PDF file, with headless Chromium (Debian's `chromium`).
    #[arg(long)]
    pub pdf: Option<PathBuf>,
    /// The Chromium binary for `--pdf`.
    #[arg(long, default_value = "chromium", requires = "pdf")]
    pub chromium: PathBuf,
}

/// What the report shows, read from a database.
struct Contents {
    source: String,
    runs: Vec<RunRecord>,
    /// Per radar (config order): its estimates, newest first.
    history: Vec<Vec<StoredEstimate>>,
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
    let html = render(&config, &contents)?;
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

/// The newest run's reference screening: the feed's latency, what was excluded and why.
fn reference_integrity(screen: Option<&ReferenceIntegrity>) -> String {
    let Some(screen) = screen else {
        return "<p class=\"note\" id=\"integrity\">The newest run recorded no test of its references (stored before they were tested).</p>".into();
    };
    let mut h = format!(
        "<p id=\"integrity\">{} reference aircraft tested against the radars. Reference feed latency: {}; taken off before the solve: {:.3} s.{}</p>",
        screen.tested_aircraft,
        match (screen.latency_s, screen.latency_sigma_s) {
            (Some(l), Some(s)) => format!("{l:.3} s ± {s:.3} s"),
            _ => "not measurable".into(),
        },
        screen.latency_removed_s,
        if screen.withdrawn {
            " <strong class=\"inconsistent\">Every reference was withdrawn: most aircraft failed their test.</strong>"
        } else {
            ""
        }
    );
    if screen.excluded.is_empty() {
        h += "<p class=\"note\">No reference aircraft was excluded.</p>";
        return h;
    }
    h += "<table id=\"excluded-references\"><thead><tr><th>aircraft</th><th>reason</th>\
          <th>statistic</th><th>limit</th><th>radars</th><th>pairs</th></tr></thead><tbody>";
    for e in &screen.excluded {
        // A quality shortfall is an indicator against its minimum, a test's a χ².
        let (statistic, limit) = match e.indicator {
            Some(i) => (
                format!("{} {}", i.label(), e.statistic),
                format!("{}", e.threshold),
            ),
            None => (
                format!("χ² {:.1}", e.statistic),
                format!("{:.1}", e.threshold),
            ),
        };
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td class=\"num\">{statistic}</td><td class=\"num\">{limit}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            esc(&e.target),
            e.reason.as_str(),
            e.radars,
            e.pairs
        );
    }
    h + "</tbody></table>"
}

/// Each radar's own tests in its newest estimate: clock drift against GPS time, the
/// share of pairs the gate removed, and whether they took it out.
fn radar_integrity(config: &Config, latest: &[Option<&StoredEstimate>]) -> String {
    let mut h = String::from(
        "<table id=\"radar-integrity\"><thead><tr><th>radar</th><th>clock drift s/h</th>\
         <th>gated %</th><th>σ at edge m</th><th>protection level m</th><th>result</th></tr></thead><tbody>",
    );
    for (r, e) in config.network.radars.iter().zip(latest) {
        let tested = e.and_then(|e| e.estimate.integrity.as_ref());
        let drift =
            match tested.and_then(|t| t.clock_drift_s_per_h.zip(t.clock_drift_sigma_s_per_h)) {
                Some((rate, sigma)) => format!("{rate:+.2} ± {sigma:.2}"),
                None => "not tested".into(),
            };
        let gated = tested
            .and_then(|t| t.gated_share)
            .map_or_else(|| "–".into(), |g| format!("{:.1}", 100.0 * g));
        let protection = tested.and_then(|t| t.protection.as_ref());
        let sigma = protection.map_or_else(
            || "–".into(),
            |p| format!("{:.1} at {:.0} km", p.sigma_m, p.range_m / 1e3),
        );
        let level = protection.map_or_else(
            || "–".into(),
            |p| match (p.state, p.level_m) {
                (ProtectionState::Protected, Some(l)) => format!("{l:.1}"),
                (state, _) => format!(
                    "<strong class=\"inconsistent\">{}{}</strong>",
                    state.as_str(),
                    p.source
                        .as_deref()
                        .map_or_else(String::new, |s| format!(": {}", esc(s)))
                ),
            },
        );
        let result = match tested {
            None => "not tested (no accepted estimate)".to_string(),
            Some(t) => match t.excluded {
                Some(x) => format!(
                    "<strong class=\"inconsistent\">excluded: {}</strong>",
                    x.as_str()
                ),
                None => "passed".to_string(),
            },
        };
        let _ = write!(
            h,
            "<tr><td>{}</td><td class=\"num\">{drift}</td><td class=\"num\">{gated}</td>\
             <td class=\"num\">{sigma}</td><td class=\"num\">{level}</td><td>{result}</td></tr>",
            esc(&r.id)
        );
    }
    h + &format!(
        "</tbody></table><p class=\"note\">A radar fails when its clock drifts more than {} σ and at least {} s/h, or when the gate removed more than {:.0} % of its pairs; it is then no one's reference and its estimate is not accepted. The protection level bounds the horizontal error of the radar's corrected plots at its farthest range, whatever one faulty source it rests on (an aircraft's GPS/ADS-B, a neighbour) did: exceeded with probability at most {:e} fault-free and {:e} once such a fault passed its test; `alarm` names a source its test found, `unmonitored` one no other source can check.</p>",
        DRIFT_Z,
        DRIFT_MIN_S_PER_H,
        100.0 * MAX_GATED_SHARE,
        PROTECTION_FAULT_FREE,
        PROTECTION_MISSED
    )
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

/// HTML-escapes text.
pub(super) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn value(e: &RadarEstimate, p: Param) -> String {
    match e.params.get(p).zip(e.sigma.get(p)) {
        Some((v, s)) => {
            let prec = p.precision();
            format!("{v:.prec$} ± {s:.prec$}")
        }
        None => "–".into(),
    }
}

/// What an absolute estimate rests on, as the datum cell's suffix.
fn rests_on(e: &RadarEstimate) -> String {
    if let Some(run) = e.held_from_run {
        return format!(" (held from run #{run})");
    }
    let with = if e.anchor_neighbours.is_empty() {
        String::new()
    } else {
        format!(" with {}", e.anchor_neighbours.join(", "))
    };
    match (e.chain_links, &e.anchor) {
        (Some(0), _) => format!(" (own GPS/ADS-B{with})"),
        (Some(1), Some(a)) => format!(" via {a}{with}, 1 link"),
        (Some(links), Some(a)) => format!(" via {a}{with}, {links} links"),
        _ if e.anchors > 0 => format!(" ({} anchors)", e.anchors),
        _ => String::new(),
    }
}

fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("–".into(), |v| format!("{v:.prec$}"))
}

fn render(config: &Config, c: &Contents) -> Result<String, CliError> {
    let draw = |e: String| CliError::Io(format!("drawing the report: {e}"));
    let mut h = String::new();
    let newest = c.runs.first();
    let _ = write!(
        h,
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>gridlock registration report</title>\
         <link rel=\"icon\" href=\"data:,\"><style>{STYLE}</style></head><body>\
         <h1>Registration report</h1><p class=\"meta\">Source: {}. {} runs{}. Generated {}.</p>",
        esc(&c.source),
        c.runs.len(),
        newest.map_or(String::new(), |r| format!(
            ", newest #{} finished {} ({} mode)",
            r.run_id,
            r.finished_at,
            r.mode.as_str()
        )),
        crate::storage::rfc3339(std::time::SystemTime::now()),
    );
    let latest: Vec<Option<&StoredEstimate>> = c.history.iter().map(|h| h.first()).collect();

    h += "<h2>Network and registration graph</h2>";
    h += &network_map(config, &latest).map_err(draw)?;

    h += "<h2>Estimates of the newest run</h2><table id=\"estimates\"><thead><tr>\
          <th>radar</th><th>against</th><th>status</th><th>datum</th>";
    for p in Param::ALL {
        let _ = write!(h, "<th>{}</th>", p.name());
    }
    h += "<th>run</th></tr></thead><tbody>";
    for (r, e) in config.network.radars.iter().zip(&latest) {
        let _ = write!(
            h,
            "<tr data-radar=\"{}\"><td>{}</td>",
            esc(&r.id),
            esc(&r.id)
        );
        match e {
            Some(stored) => {
                let e = &stored.estimate;
                let datum = match (e.datum, &e.relative_to) {
                    (Some(Datum::Relative), Some(m)) => format!("relative to {m}"),
                    (Some(d), _) => format!("{}{}", d.as_str(), rests_on(e)),
                    (None, _) => "–".into(),
                };
                let _ = write!(
                    h,
                    "<td>{}</td><td class=\"{}\">{}</td><td>{}</td>",
                    esc(e.reference.as_deref().unwrap_or("–")),
                    e.status.as_str(),
                    e.status.as_str(),
                    esc(&datum)
                );
                for p in Param::ALL {
                    let _ = write!(
                        h,
                        "<td class=\"num\" data-param=\"{}\">{}</td>",
                        p.name(),
                        value(e, p)
                    );
                }
                let _ = write!(h, "<td class=\"num\">{}</td>", stored.run_id);
            }
            None => h += "<td colspan=\"10\">no estimate stored</td>",
        }
        h += "</tr>";
    }
    h += "</tbody></table><p class=\"note\">± one standard deviation, in the estimate's datum \
          (absolute: anchored on GPS/ADS-B; relative: against the uncalibrated master's unknown bias).</p>";

    h += "<h2>Integrity of the GPS/ADS-B references</h2>";
    h += &reference_integrity(newest.and_then(|r| r.references.as_ref()));
    h += "<h2>Integrity of the radars</h2>";
    h += &radar_integrity(config, &latest);

    h += "<h2>Links: pairs, rejections, conditioning</h2><table id=\"links\"><thead><tr>\
          <th>radar</th><th>against</th><th>pairs</th><th>rejected</th><th>rejected %</th>\
          <th>χ²/dof</th><th>condition</th><th>residual RMS m</th><th>by association</th></tr></thead><tbody>";
    for (r, e) in config.network.radars.iter().zip(&latest) {
        let Some(e) = e.map(|s| &s.estimate) else {
            continue;
        };
        let total = (e.pairs + e.rejected_pairs).max(1) as f64;
        let association = e.association.map_or("–".into(), |a| {
            format!("{} of {}", a.gated_pairs, a.identity_pairs + a.gated_pairs)
        });
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{:.1}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            esc(&r.id),
            esc(e.reference.as_deref().unwrap_or("–")),
            e.pairs,
            e.rejected_pairs,
            100.0 * e.rejected_pairs as f64 / total,
            opt(e.chi2_per_dof, 2),
            opt(e.condition, 0),
            opt(e.residual_rms_m, 1),
            association,
        );
    }
    h += "</tbody></table>";

    h += "<h2>Split distance over time</h2>";
    h += &split_chart(&c.runs).map_err(draw)?;

    h += "<h2>Residuals against the expected distribution</h2>";
    let with_residuals: Vec<(&str, &StoredEstimate, &ResidualSummary)> = config
        .network
        .radars
        .iter()
        .zip(&latest)
        .filter_map(|(r, e)| {
            let e = (*e)?;
            Some((r.id.as_str(), e, e.estimate.residuals.as_ref()?))
        })
        .collect();
    if with_residuals.is_empty() {
        h += "<p class=\"note\" id=\"residuals\">No stored estimate has residuals (runs stored \
              before they were kept, or no solved link).</p>";
    } else {
        h += "<p class=\"note\">Each radar's east/north residuals against its link at its newest \
              estimate, whitened by each pair's covariance: where the noise model holds these are \
              standard normal (the curve). A sample of at most 4 000 pairs a link; pairs beyond the \
              outlier gate are counted, not drawn.</p>\
              <table id=\"residuals\"><thead><tr><th>radar</th><th>against</th><th>run</th><th>pairs</th>\
              <th>beyond the gate</th><th>mean</th><th>standard deviation (expected 1)</th></tr></thead><tbody>";
        for (radar, e, r) in &with_residuals {
            let _ = write!(
                h,
                "<tr data-radar=\"{}\"><td>{}</td><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
                 <td class=\"num\">{}</td><td class=\"num\">{:.3}</td><td class=\"num\">{:.3}</td></tr>",
                esc(radar),
                esc(radar),
                esc(e.estimate.reference.as_deref().unwrap_or("–")),
                e.run_id,
                r.pairs,
                r.beyond_gate,
                r.mean,
                r.sd,
            );
        }
        h += "</tbody></table><div class=\"charts\">";
        for (radar, e, r) in &with_residuals {
            let against = e.estimate.reference.as_deref().unwrap_or("–");
            h += &residual_histogram(radar, against, r).map_err(draw)?;
        }
        h += "</div>";
    }

    h += "<h2>History of each radar's estimates (accepted runs, ±σ)</h2>";
    for (r, hist) in config.network.radars.iter().zip(&c.history) {
        let accepted: Vec<&StoredEstimate> = hist
            .iter()
            .rev()
            .filter(|e| e.estimate.status == crate::registration::Status::Accepted)
            .collect();
        let _ = write!(h, "<h3>{}</h3><div class=\"charts\">", esc(&r.id));
        if accepted.is_empty() {
            h += "<p class=\"note\">no accepted estimate in these runs</p>";
        }
        for p in Param::ALL {
            let points: Vec<(f64, f64, f64)> = accepted
                .iter()
                .filter_map(|e| {
                    let (v, s) = e.estimate.params.get(p).zip(e.estimate.sigma.get(p))?;
                    Some((e.run_id as f64, v, s))
                })
                .collect();
            if !points.is_empty() {
                h += &history_chart(p.name(), &points).map_err(draw)?;
            }
        }
        h += "</div>";
    }
    h += "</body></html>\n";
    Ok(h)
}

const STYLE: &str = "body{font:14px/1.45 system-ui,sans-serif;margin:24px;color:#1b2733;max-width:1200px}\
    h1{font-size:22px;margin:0 0 4px}h2{font-size:16px;margin:28px 0 8px;border-bottom:1px solid #ccd5de}\
    h3{font-size:14px;margin:16px 0 4px}.meta,.note{color:#5b6b7b}\
    table{border-collapse:collapse;font-variant-numeric:tabular-nums}\
    th,td{padding:3px 8px;border-bottom:1px solid #e2e8ee;text-align:left;white-space:nowrap}\
    td.num{text-align:right}.accepted{color:#1a7f4b}.ill_conditioned,.inconsistent,.held{color:#a3640b}\
    .insufficient_data,.uncalibrated{color:#b42318}.charts{display:flex;flex-wrap:wrap;gap:8px}";
