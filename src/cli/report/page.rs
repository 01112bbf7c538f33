//! The report's HTML page: its sections, each a function, and the small formatters they
//! share.

use std::fmt::Write as _;

use super::charts::{history_chart, network_map, residual_histogram, split_chart};
use super::{Contents, esc};
use crate::cli::CliError;
use crate::config::Config;
use crate::domain::params::{Datum, Param};
use crate::registration::integrity::{
    DRIFT_MIN_S_PER_H, DRIFT_Z, MAX_GATED_SHARE, PROTECTION_FAULT_FREE, PROTECTION_MISSED,
    ProtectionState, ReferenceIntegrity,
};
use crate::registration::{RadarEstimate, ResidualSummary};
use crate::storage::StoredEstimate;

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
    let mut h = header(c);
    h += "<h2>Network and registration graph</h2>";
    h += &network_map(config, &latest).map_err(draw)?;

    h += &estimates_table(config, &latest);
    h += "<h2>Integrity of the GPS/ADS-B references</h2>";
    h += &reference_integrity(c.runs.first().and_then(|r| r.references.as_ref()));
    h += "<h2>Integrity of the radars</h2>";
    h += &radar_integrity(config, &latest);

    h += &links_table(config, &latest);
    h += "<h2>Split distance over time</h2>";
    h += &split_chart(&c.runs).map_err(draw)?;

    h += &residuals_section(config, &latest)?;
    h += &history_section(config, &c.history)?;
    h += "</body></html>\n";
    Ok(h)
}

fn draw(e: String) -> CliError {
    CliError::Io(format!("drawing the report: {e}"))
}

/// The page's head and the line saying what it was made from.
fn header(c: &Contents) -> String {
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
    h
}

/// The newest estimate of each radar, with its datum and what it rests on.
fn estimates_table(config: &Config, latest: &[Option<&StoredEstimate>]) -> String {
    let mut h = String::new();
    h += "<h2>Estimates of the newest run</h2><table id=\"estimates\"><thead><tr>\
          <th>radar</th><th>against</th><th>status</th><th>datum</th>";
    for p in Param::ALL {
        let _ = write!(h, "<th>{}</th>", p.name());
    }
    h += "<th>run</th></tr></thead><tbody>";
    for (r, e) in config.network.radars.iter().zip(latest) {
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
    h
}

/// Each link's pairs, rejections, fit and conditioning.
fn links_table(config: &Config, latest: &[Option<&StoredEstimate>]) -> String {
    let mut h = String::new();
    h += "<h2>Links: pairs, rejections, conditioning</h2><table id=\"links\"><thead><tr>\
          <th>radar</th><th>against</th><th>pairs</th><th>rejected</th><th>rejected %</th>\
          <th>χ²/dof</th><th>condition</th><th>residual RMS m</th><th>by association</th></tr></thead><tbody>";
    for (r, e) in config.network.radars.iter().zip(latest) {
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
    h
}

/// Each radar's whitened residuals against its link: a table and a histogram each.
fn residuals_section(
    config: &Config,
    latest: &[Option<&StoredEstimate>],
) -> Result<String, CliError> {
    let mut h = String::new();
    h += "<h2>Residuals against the expected distribution</h2>";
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
    Ok(h)
}

/// Each radar's accepted estimates over the runs, a chart per parameter.
fn history_section(config: &Config, history: &[Vec<StoredEstimate>]) -> Result<String, CliError> {
    let mut h = String::new();
    h += "<h2>History of each radar's estimates (accepted runs, ±σ)</h2>";
    for (r, hist) in config.network.radars.iter().zip(history) {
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
    Ok(h)
}

const STYLE: &str = "body{font:14px/1.45 system-ui,sans-serif;margin:24px;color:#1b2733;max-width:1200px}\
    h1{font-size:22px;margin:0 0 4px}h2{font-size:16px;margin:28px 0 8px;border-bottom:1px solid #ccd5de}\
    h3{font-size:14px;margin:16px 0 4px}.meta,.note{color:#5b6b7b}\
    table{border-collapse:collapse;font-variant-numeric:tabular-nums}\
    th,td{padding:3px 8px;border-bottom:1px solid #e2e8ee;text-align:left;white-space:nowrap}\
    td.num{text-align:right}.accepted{color:#1a7f4b}.ill_conditioned,.inconsistent,.held{color:#a3640b}\
    .insufficient_data,.uncalibrated{color:#b42318}.charts{display:flex;flex-wrap:wrap;gap:8px}";
