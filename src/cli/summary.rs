//! The estimate's table for a terminal, and its comparison with a simulation's truth.

use std::path::Path;

use crate::domain::params::{Datum, Param};
use crate::registration::{NetworkSolution, RadarEstimate};
use crate::simulate::{ParamError, Truth};

use super::CliError;

/// The simulator's truth.json.
pub(super) fn read_truth(path: &Path) -> Result<Truth, CliError> {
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
pub(super) fn against_truth(
    solution: &NetworkSolution,
    truth: &Truth,
) -> Vec<(String, Option<ParamError>)> {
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

pub(super) fn against_truth_json(solution: &NetworkSolution, truth: &Truth) -> serde_json::Value {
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
pub(super) const LEGEND: &str = "\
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
pub(crate) fn table(solution: &NetworkSolution, truth: Option<&Truth>) -> String {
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

pub(super) fn row(e: &RadarEstimate) -> String {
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
