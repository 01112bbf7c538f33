//! `gridlock report`: one self-contained HTML file for surveillance engineers, from a
//! service's database or from an offline estimate: the network map and registration
//! graph, each radar's estimates with sigmas and datum, their history with ±σ bands, the
//! split distance raw and corrected over the runs, and the pairs, rejections and
//! conditioning of every link. Figures drawn with plotters (SVG, inline); no external
//! asset, no script.

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;
use plotters::prelude::*;

use super::{CliError, EstimateArgs, Format, Solved, solve};
use crate::config::Config;
use crate::domain::params::{Datum, Param};
use crate::registration::integrity::{
    DRIFT_MIN_S_PER_H, DRIFT_Z, MAX_GATED_SHARE, PROTECTION_FAULT_FREE, PROTECTION_MISSED,
    ProtectionState, ReferenceIntegrity,
};
use crate::registration::{RESIDUAL_HISTOGRAM_HALF, ResidualSummary};
use crate::storage::{Reader, RunInput, RunRecord, Store, StoredEstimate, Trigger, redact};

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
                solution,
                observations,
                plots: n_plots,
                references,
                data_time,
                ..
            } = solve(&estimate)?;
            let residuals =
                crate::registration::residuals(&config.network, &observations, &solution);
            let file = temp_path("db");
            let store = Store::open(&format!("sqlite://{}", file.display()), "report").await?;
            let term = store.begin_term("report").await?;
            let now = std::time::SystemTime::now();
            store
                .insert_run(
                    &term,
                    RunInput {
                        started: now,
                        finished: now,
                        trigger: Trigger::Manual,
                        plots: n_plots,
                        reference_points: references,
                        data_time,
                        split: None,
                        solution: &solution,
                        residuals: &residuals,
                        changes: &mut |_| Vec::new(),
                    },
                )
                .await?;
            let source = format!("offline estimate of {}", plots.display());
            let c = read(&store.reader(), &config, 1, source).await;
            store.close().await;
            for suffix in ["", "-wal", "-shm"] {
                let _ = std::fs::remove_file(format!("{}{suffix}", file.display()));
            }
            c?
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
        let tested = e.and_then(|e| e.integrity.as_ref());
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
fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn value(e: &StoredEstimate, p: Param) -> String {
    match e.params.get(p).zip(e.sigma.get(p)) {
        Some((v, s)) => {
            let prec = p.precision();
            format!("{v:.prec$} ± {s:.prec$}")
        }
        None => "–".into(),
    }
}

/// What an absolute estimate rests on, as the datum cell's suffix.
fn rests_on(e: &StoredEstimate) -> String {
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
            Some(e) => {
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
                let _ = write!(h, "<td class=\"num\">{}</td>", e.run_id);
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
        let Some(e) = e else { continue };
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
            Some((r.id.as_str(), e, e.residuals.as_ref()?))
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
                esc(e.reference.as_deref().unwrap_or("–")),
                e.run_id,
                r.pairs,
                r.beyond_gate,
                r.mean,
                r.sd,
            );
        }
        h += "</tbody></table><div class=\"charts\">";
        for (radar, e, r) in &with_residuals {
            let against = e.reference.as_deref().unwrap_or("–");
            h += &residual_histogram(radar, against, r).map_err(draw)?;
        }
        h += "</div>";
    }

    h += "<h2>History of each radar's estimates (accepted runs, ±σ)</h2>";
    for (r, hist) in config.network.radars.iter().zip(&c.history) {
        let accepted: Vec<&StoredEstimate> = hist
            .iter()
            .rev()
            .filter(|e| e.status == crate::registration::Status::Accepted)
            .collect();
        let _ = write!(h, "<h3>{}</h3><div class=\"charts\">", esc(&r.id));
        if accepted.is_empty() {
            h += "<p class=\"note\">no accepted estimate in these runs</p>";
        }
        for p in Param::ALL {
            let points: Vec<(f64, f64, f64)> = accepted
                .iter()
                .filter_map(|e| {
                    let (v, s) = e.params.get(p).zip(e.sigma.get(p))?;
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

/// The sites in one plane: east/north of the first radar, metres.
fn plane(config: &Config) -> Vec<(f64, f64)> {
    let Some(first) = config.network.radars.first() else {
        return Vec::new();
    };
    config
        .network
        .radars
        .iter()
        .map(|r| {
            let d = r.site.origin - first.site.origin;
            (
                first.site.basis.column(0).dot(&d),
                first.site.basis.column(1).dot(&d),
            )
        })
        .collect()
}

fn network_map(config: &Config, latest: &[Option<&StoredEstimate>]) -> Result<String, String> {
    let sites = plane(config);
    let reach: Vec<f64> = config
        .network
        .radars
        .iter()
        .map(|r| r.coverage_m.unwrap_or(150_000.0))
        .collect();
    let km = |v: f64| v / 1000.0;
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for ((x, y), r) in sites.iter().zip(&reach) {
        x0 = x0.min(km(x - r));
        x1 = x1.max(km(x + r));
        y0 = y0.min(km(y - r));
        y1 = y1.max(km(y + r));
    }
    let (w, h) = (
        760u32,
        (760.0 * (y1 - y0) / (x1 - x0).max(1.0)).clamp(300.0, 900.0) as u32,
    );
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("east, km")
            .y_desc("north, km")
            .light_line_style(RGBColor(238, 242, 246))
            .draw()
            .map_err(|e| e.to_string())?;
        for (i, ((x, y), r)) in sites.iter().zip(&reach).enumerate() {
            let colour = Palette99::pick(i);
            let ring: Vec<(f64, f64)> = (0..=72)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / 72.0;
                    (km(x + r * a.sin()), km(y + r * a.cos()))
                })
                .collect();
            chart
                .draw_series(LineSeries::new(ring, colour.mix(0.5)))
                .map_err(|e| e.to_string())?;
        }
        for (i, e) in latest.iter().enumerate() {
            let Some(against) = e.and_then(|e| e.reference.as_deref()) else {
                continue;
            };
            if let Some(j) = config.network.radar_index(against) {
                chart
                    .draw_series(LineSeries::new(
                        [
                            (km(sites[i].0), km(sites[i].1)),
                            (km(sites[j].0), km(sites[j].1)),
                        ],
                        BLACK.stroke_width(2),
                    ))
                    .map_err(|e| e.to_string())?;
            }
        }
        for (i, (r, (x, y))) in config.network.radars.iter().zip(&sites).enumerate() {
            let label = match latest[i] {
                Some(e) => format!("{} ({})", r.id, e.status.as_str()),
                None => r.id.clone(),
            };
            chart
                .draw_series([EmptyElement::at((km(*x), km(*y)))
                    + TriangleMarker::new((0, 0), 7, Palette99::pick(i).filled())
                    + Text::new(label, (9, -14), ("sans-serif", 14))])
                .map_err(|e| e.to_string())?;
        }
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(format!(
        "<figure id=\"map\">{svg}<figcaption>Sites (triangles), coverage (circles), and the registration graph: each line joins a radar to the one it was registered against in the newest run.</figcaption></figure>"
    ))
}

/// Seconds since the Unix epoch of an RFC 3339 instant.
fn epoch_s(rfc3339: &str) -> Option<f64> {
    let t = humantime::parse_rfc3339(rfc3339).ok()?;
    Some(t.duration_since(std::time::UNIX_EPOCH).ok()?.as_secs_f64())
}

/// A time axis label: UTC time of day of seconds since the epoch.
fn utc_time_of_day(epoch_s: f64) -> String {
    let s = epoch_s.rem_euclid(86_400.0) as u64;
    format!("{:02}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

fn split_chart(runs: &[RunRecord]) -> Result<String, String> {
    // Against the time each run finished (its figures are of the data just before).
    let points: Vec<(f64, f64, Option<f64>)> = runs
        .iter()
        .rev()
        .filter_map(|r| {
            let s = r.split?;
            Some((
                epoch_s(&r.finished_at)?,
                s.raw_median_m?,
                s.corrected_median_m,
            ))
        })
        .collect();
    if points.is_empty() {
        return Ok("<p class=\"note\" id=\"split\">No run recorded a split distance (offline estimates and runs without a target seen by two radars have none).</p>".into());
    }
    let x0 = points[0].0;
    let x1 = points[points.len() - 1].0.max(x0 + 1.0);
    let hi = points
        .iter()
        .map(|p| p.1.max(p.2.unwrap_or(0.0)))
        .fold(0.0, f64::max)
        * 1.1;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 260)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(x0..x1, 0.0..hi.max(1.0))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("time the run finished, UTC")
            .x_label_formatter(&|x| utc_time_of_day(*x))
            .x_labels(6)
            .y_desc("median split, m")
            .draw()
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(LineSeries::new(points.iter().map(|p| (p.0, p.1)), RED))
            .map_err(|e| e.to_string())?
            .label("raw")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], RED));
        chart
            .draw_series(LineSeries::new(
                points.iter().filter_map(|p| Some((p.0, p.2?))),
                GREEN,
            ))
            .map_err(|e| e.to_string())?
            .label("corrected with the run's estimates")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], GREEN));
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(format!(
        "<figure id=\"split\">{svg}<figcaption>Median distance between radars' time-aligned positions of the same target over the last two minutes of data at each run, raw and with that run's corrections.</figcaption></figure>"
    ))
}

fn history_chart(name: &str, points: &[(f64, f64, f64)]) -> Result<String, String> {
    let (x0, x1) = (points[0].0 - 0.5, points[points.len() - 1].0 + 0.5);
    let lo = points.iter().map(|p| p.1 - p.2).fold(f64::MAX, f64::min);
    let hi = points.iter().map(|p| p.1 + p.2).fold(f64::MIN, f64::max);
    let pad = ((hi - lo) * 0.1).max(1e-9);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (380, 200)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(name, ("sans-serif", 14))
            .margin(6)
            .x_label_area_size(24)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, (lo - pad)..(hi + pad))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("run")
            .x_labels(5)
            .y_labels(5)
            .draw()
            .map_err(|e| e.to_string())?;
        let band: Vec<(f64, f64)> = points
            .iter()
            .map(|p| (p.0, p.1 + p.2))
            .chain(points.iter().rev().map(|p| (p.0, p.1 - p.2)))
            .collect();
        chart
            .draw_series([Polygon::new(band, BLUE.mix(0.18))])
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(LineSeries::new(points.iter().map(|p| (p.0, p.1)), BLUE))
            .map_err(|e| e.to_string())?;
        // Each run's estimate with its ±σ bar (visible with a single run too).
        chart
            .draw_series(points.iter().map(|p| {
                PathElement::new([(p.0, p.1 - p.2), (p.0, p.1 + p.2)], BLUE.stroke_width(1))
            }))
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(
                points
                    .iter()
                    .map(|p| Circle::new((p.0, p.1), 3, BLUE.filled())),
            )
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(format!(
        "<figure class=\"history\" data-param=\"{name}\">{svg}</figure>"
    ))
}

/// A radar's whitened residual components against the standard normal density.
fn residual_histogram(radar: &str, against: &str, r: &ResidualSummary) -> Result<String, String> {
    const HALF: f64 = RESIDUAL_HISTOGRAM_HALF;
    let width = 2.0 * HALF / r.histogram.len().max(1) as f64;
    let counts = &r.histogram;
    let total = 2 * r.pairs;
    let density = |c: usize| c as f64 / (total.max(1) as f64 * width);
    let normal = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
    let top = counts
        .iter()
        .map(|&c| density(c))
        .fold(normal(0.0), f64::max)
        * 1.1;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (380, 220)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("{radar} against {against}"), ("sans-serif", 14))
            .margin(6)
            .x_label_area_size(26)
            .y_label_area_size(44)
            .build_cartesian_2d(-HALF..HALF, 0.0..top)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("whitened residual")
            .y_desc("density")
            .draw()
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(counts.iter().enumerate().map(|(i, &c)| {
                let x0 = -HALF + i as f64 * width;
                Rectangle::new(
                    [(x0, 0.0), (x0 + width, density(c))],
                    BLUE.mix(0.35).filled(),
                )
            }))
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(LineSeries::new(
                (0..=160).map(|k| {
                    let x = -HALF + k as f64 * 2.0 * HALF / 160.0;
                    (x, normal(x))
                }),
                BLACK.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(format!(
        "<figure class=\"residuals\" data-radar=\"{}\">{svg}</figure>",
        esc(radar)
    ))
}
