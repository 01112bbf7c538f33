//! The report's HTML page: its sections, each a function returning maud markup (every
//! interpolated value escaped), and the small formatters they share.

use maud::{DOCTYPE, Markup, PreEscaped, html};

use super::Contents;
use super::charts::{history_chart, network_map, residual_histogram, split_chart};
use crate::cli::CliError;
use crate::config::Config;
use crate::domain::params::{Datum, Param};
use crate::registration::integrity::{
    DRIFT_MIN_S_PER_H, DRIFT_Z, MAX_GATED_SHARE, PROTECTION_FAULT_FREE, PROTECTION_MISSED,
    ProtectionLevel, ProtectionState, RadarIntegrity, ReferenceIntegrity,
};
use crate::registration::{RadarEstimate, ResidualSummary};
use crate::storage::StoredEstimate;

/// The newest run's reference screening: the feed's latency, what was excluded and why.
fn reference_integrity(screen: Option<&ReferenceIntegrity>) -> Markup {
    let Some(screen) = screen else {
        return html! {
            p.note #integrity { "The newest run recorded no test of its references (stored before they were tested)." }
        };
    };
    let latency = match (screen.latency_s, screen.latency_sigma_s) {
        (Some(l), Some(s)) => format!("{l:.3} s ± {s:.3} s"),
        _ => "not measurable".into(),
    };
    html! {
        p #integrity {
            (screen.tested_aircraft) " reference aircraft tested against the radars. Reference feed latency: "
            (latency) "; taken off before the solve: " (format!("{:.3}", screen.latency_removed_s)) " s."
            @if screen.withdrawn {
                " " strong.inconsistent { "Every reference was withdrawn: most aircraft failed their test." }
            }
        }
        @if screen.excluded.is_empty() {
            p.note { "No reference aircraft was excluded." }
        } @else {
            table #excluded-references {
                thead { tr { th { "aircraft" } th { "reason" } th { "statistic" } th { "limit" } th { "radars" } th { "pairs" } } }
                tbody {
                    @for e in &screen.excluded {
                        // A quality shortfall is an indicator against its minimum, a test's a χ².
                        @let (statistic, limit) = match e.indicator {
                            Some(i) => (format!("{} {}", i.label(), e.statistic), format!("{}", e.threshold)),
                            None => (format!("χ² {:.1}", e.statistic), format!("{:.1}", e.threshold)),
                        };
                        tr {
                            td { (e.target) } td { (e.reason.as_str()) }
                            td.num { (statistic) } td.num { (limit) }
                            td.num { (e.radars) } td.num { (e.pairs) }
                        }
                    }
                }
            }
        }
    }
}

/// A radar's protection level, or the state that stands in for it.
fn protection_cell(p: Option<&ProtectionLevel>) -> Markup {
    html! {
        @match p {
            None => "–",
            Some(p) => @match (p.state, p.level_m) {
                (ProtectionState::Protected, Some(l)) => (format!("{l:.1}")),
                (state, _) => strong.inconsistent {
                    (state.as_str())
                    @if let Some(source) = &p.source { ": " (source) }
                },
            },
        }
    }
}

/// One radar's row of its own tests.
fn radar_integrity_row(radar: &str, tested: Option<&RadarIntegrity>) -> Markup {
    let drift = match tested.and_then(|t| t.clock_drift_s_per_h.zip(t.clock_drift_sigma_s_per_h)) {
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
    html! {
        tr {
            td { (radar) } td.num { (drift) } td.num { (gated) } td.num { (sigma) }
            td.num { (protection_cell(protection)) }
            td {
                @match tested {
                    None => "not tested (no accepted estimate)",
                    Some(t) => @match t.excluded {
                        Some(x) => strong.inconsistent { "excluded: " (x.as_str()) },
                        None => "passed",
                    },
                }
            }
        }
    }
}

/// Each radar's own tests in its newest estimate: clock drift against GPS time, the
/// share of pairs the gate removed, and whether they took it out.
fn radar_integrity(config: &Config, latest: &[Option<&StoredEstimate>]) -> Markup {
    html! {
        table #radar-integrity {
            thead { tr {
                th { "radar" } th { "clock drift s/h" } th { "gated %" } th { "σ at edge m" }
                th { "protection level m" } th { "result" }
            } }
            tbody {
                @for (r, e) in config.network.radars.iter().zip(latest) {
                    (radar_integrity_row(&r.id, e.and_then(|e| e.estimate.integrity.as_ref())))
                }
            }
        }
        p.note {
            (format!(
                "A radar fails when its clock drifts more than {} σ and at least {} s/h, or when the gate removed more than {:.0} % of its pairs; it is then no one's reference and its estimate is not accepted. The protection level bounds the horizontal error of the radar's corrected plots at its farthest range, whatever one faulty source it rests on (an aircraft's GPS/ADS-B, a neighbour) did: exceeded with probability at most {:e} fault-free and {:e} once such a fault passed its test; `alarm` names a source its test found, `unmonitored` one no other source can check.",
                DRIFT_Z,
                DRIFT_MIN_S_PER_H,
                100.0 * MAX_GATED_SHARE,
                PROTECTION_FAULT_FREE,
                PROTECTION_MISSED
            ))
        }
    }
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

/// The report's page: its sections in order.
pub(super) fn render(config: &Config, c: &Contents) -> Result<String, CliError> {
    let latest: Vec<Option<&StoredEstimate>> = c.history.iter().map(|h| h.first()).collect();
    let page = html! {
        (DOCTYPE)
        html lang="en" {
            head {
                meta charset="utf-8";
                title { "gridlock registration report" }
                link rel="icon" href="data:,";
                style { (PreEscaped(STYLE)) }
            }
            body {
                (header(c))
                h2 { "Network and registration graph" }
                (network_map(config, &latest).map_err(draw)?)
                (estimates_table(config, &latest))
                (super::reported::reported_section(config, &latest, &c.reported))
                h2 { "Integrity of the GPS/ADS-B references" }
                (reference_integrity(c.runs.first().and_then(|r| r.references.as_ref())))
                h2 { "Integrity of the radars" }
                (radar_integrity(config, &latest))
                (links_table(config, &latest))
                h2 { "Split distance over time" }
                (split_chart(&c.runs).map_err(draw)?)
                (residuals_section(config, &latest)?)
                (history_section(config, &c.history)?)
            }
        }
    };
    Ok(page.into_string() + "\n")
}

fn draw(e: String) -> CliError {
    CliError::Io(format!("drawing the report: {e}"))
}

/// The page's title and the line saying what it was made from.
fn header(c: &Contents) -> Markup {
    html! {
        h1 { "Registration report" }
        p.meta {
            "Source: " (c.source) ". " (c.runs.len()) " runs"
            @if let Some(r) = c.runs.first() {
                ", newest #" (r.run_id) " finished " (r.finished_at) " (" (r.mode.as_str()) " mode)"
            }
            ". Generated " (crate::storage::rfc3339(std::time::SystemTime::now())) "."
        }
    }
}

/// A stored estimate's cells after the radar's name: reference, status, datum, values, run.
fn estimate_cells(stored: &StoredEstimate) -> Markup {
    let e = &stored.estimate;
    let datum = match (e.datum, &e.relative_to) {
        (Some(Datum::Relative), Some(m)) => format!("relative to {m}"),
        (Some(d), _) => format!("{}{}", d.as_str(), rests_on(e)),
        (None, _) => "–".into(),
    };
    html! {
        td { (e.reference.as_deref().unwrap_or("–")) }
        td class=(e.status.as_str()) { (e.status.as_str()) }
        td { (datum) }
        @for p in Param::ALL {
            td.num data-param=(p.name()) { (value(e, p)) }
        }
        td.num { (stored.run_id) }
    }
}

/// The newest estimate of each radar, with its datum and what it rests on.
fn estimates_table(config: &Config, latest: &[Option<&StoredEstimate>]) -> Markup {
    html! {
        h2 { "Estimates of the newest run" }
        table #estimates {
            thead { tr {
                th { "radar" } th { "against" } th { "status" } th { "datum" }
                @for p in Param::ALL { th { (p.name()) } }
                th { "run" }
            } }
            tbody {
                @for (r, e) in config.network.radars.iter().zip(latest) {
                    tr data-radar=(r.id) {
                        td { (r.id) }
                        @match e {
                            Some(stored) => (estimate_cells(stored)),
                            None => td colspan="10" { "no estimate stored" },
                        }
                    }
                }
            }
        }
        p.note {
            "± one standard deviation, in the estimate's datum (absolute: anchored on GPS/ADS-B; relative: against the uncalibrated master's unknown bias)."
        }
    }
}

/// Each link's pairs, rejections, fit and conditioning.
fn links_table(config: &Config, latest: &[Option<&StoredEstimate>]) -> Markup {
    html! {
        h2 { "Links: pairs, rejections, conditioning" }
        table #links {
            thead { tr {
                th { "radar" } th { "against" } th { "pairs" } th { "rejected" } th { "rejected %" }
                th { "χ²/dof" } th { "condition" } th { "residual RMS m" } th { "by association" }
            } }
            tbody {
                @for (r, e) in config.network.radars.iter().zip(latest) {
                    @if let Some(e) = e.map(|s| &s.estimate) {
                        @let total = (e.pairs + e.rejected_pairs).max(1) as f64;
                        tr {
                            td { (r.id) }
                            td { (e.reference.as_deref().unwrap_or("–")) }
                            td.num { (e.pairs) }
                            td.num { (e.rejected_pairs) }
                            td.num { (format!("{:.1}", 100.0 * e.rejected_pairs as f64 / total)) }
                            td.num { (opt(e.chi2_per_dof, 2)) }
                            td.num { (opt(e.condition, 0)) }
                            td.num { (opt(e.residual_rms_m, 1)) }
                            td.num {
                                @match e.association {
                                    Some(a) => (format!("{} of {}", a.gated_pairs, a.identity_pairs + a.gated_pairs)),
                                    None => "–",
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Each radar's whitened residuals against its link: a table and a histogram each.
fn residuals_section(
    config: &Config,
    latest: &[Option<&StoredEstimate>],
) -> Result<Markup, CliError> {
    let with_residuals: Vec<(&str, &StoredEstimate, &ResidualSummary)> = config
        .network
        .radars
        .iter()
        .zip(latest)
        .filter_map(|(r, e)| {
            let e = (*e)?;
            Some((r.id.as_str(), e, e.estimate.residuals.as_ref()?))
        })
        .collect();
    let against = |e: &StoredEstimate| e.estimate.reference.clone().unwrap_or_else(|| "–".into());
    let histograms = with_residuals
        .iter()
        .map(|(radar, e, r)| residual_histogram(radar, &against(e), r).map_err(draw))
        .collect::<Result<Vec<Markup>, CliError>>()?;
    Ok(html! {
        h2 { "Residuals against the expected distribution" }
        @if with_residuals.is_empty() {
            p.note #residuals {
                "No stored estimate has residuals (runs stored before they were kept, or no solved link)."
            }
        } @else {
            p.note {
                "Each radar's east/north residuals against its link at its newest estimate, whitened by each pair's covariance: where the noise model holds these are standard normal (the curve). A sample of at most 4 000 pairs a link; pairs beyond the outlier gate are counted, not drawn."
            }
            table #residuals {
                thead { tr {
                    th { "radar" } th { "against" } th { "run" } th { "pairs" }
                    th { "beyond the gate" } th { "mean" } th { "standard deviation (expected 1)" }
                } }
                tbody {
                    @for (radar, e, r) in &with_residuals {
                        tr data-radar=(radar) {
                            td { (radar) } td { (against(e)) }
                            td.num { (e.run_id) } td.num { (r.pairs) } td.num { (r.beyond_gate) }
                            td.num { (format!("{:.3}", r.mean)) } td.num { (format!("{:.3}", r.sd)) }
                        }
                    }
                }
            }
            div.charts { @for h in &histograms { (h) } }
        }
    })
}

/// Each radar's accepted estimates over the runs, a chart per parameter.
fn history_section(config: &Config, history: &[Vec<StoredEstimate>]) -> Result<Markup, CliError> {
    let mut radars = Vec::new();
    for (r, hist) in config.network.radars.iter().zip(history) {
        let accepted: Vec<&StoredEstimate> = hist
            .iter()
            .rev()
            .filter(|e| e.estimate.status == crate::registration::Status::Accepted)
            .collect();
        let mut charts = Vec::new();
        for p in Param::ALL {
            let points: Vec<(f64, f64, f64)> = accepted
                .iter()
                .filter_map(|e| {
                    let (v, s) = e.estimate.params.get(p).zip(e.estimate.sigma.get(p))?;
                    Some((e.run_id as f64, v, s))
                })
                .collect();
            if !points.is_empty() {
                charts.push(history_chart(p.name(), &points).map_err(draw)?);
            }
        }
        radars.push((r.id.as_str(), accepted.is_empty(), charts));
    }
    Ok(html! {
        h2 { "History of each radar's estimates (accepted runs, ±σ)" }
        @for (radar, none, charts) in &radars {
            h3 { (radar) }
            div.charts {
                @if *none { p.note { "no accepted estimate in these runs" } }
                @for c in charts { (c) }
            }
        }
    })
}

const STYLE: &str = "body{font:14px/1.45 system-ui,sans-serif;margin:24px;color:#1b2733;max-width:1200px}\
    h1{font-size:22px;margin:0 0 4px}h2{font-size:16px;margin:28px 0 8px;border-bottom:1px solid #ccd5de}\
    h3{font-size:14px;margin:16px 0 4px}.meta,.note{color:#5b6b7b}\
    table{border-collapse:collapse;font-variant-numeric:tabular-nums}\
    th,td{padding:3px 8px;border-bottom:1px solid #e2e8ee;text-align:left;white-space:nowrap}\
    td.num{text-align:right}.accepted{color:#1a7f4b}.ill_conditioned,.inconsistent,.held{color:#a3640b}\
    .insufficient_data,.uncalibrated{color:#b42318}.charts{display:flex;flex-wrap:wrap;gap:8px}";
