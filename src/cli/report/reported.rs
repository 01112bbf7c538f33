//! The report's table of other systems' CAT063 (`gridlock report --cat063`): each
//! system's reported biases of a radar beside gridlock's newest accepted estimates, with
//! the difference in the reported units and in gridlock's sigmas.

use maud::{Markup, html};

use crate::config::Config;
use crate::domain::RadarIdx;
use crate::ingest::asterix::Reported;
use crate::ingest::asterix::compare::{ReportedBias, reported};
use crate::registration::{RadarEstimate, Status};
use crate::storage::StoredEstimate;

/// The section; empty when nothing was reported.
pub(super) fn reported_section(
    config: &Config,
    latest: &[Option<&StoredEstimate>],
    reported_by: &[Vec<Reported>],
) -> Markup {
    if reported_by.iter().all(Vec::is_empty) {
        return html! {};
    }
    // Only an accepted (or held) estimate is a value to be compared with.
    let usable = |r: RadarIdx| {
        latest
            .get(r.index())
            .copied()
            .flatten()
            .map(|s| &s.estimate)
            .filter(|e| matches!(e.status, Status::Accepted | Status::Held))
    };
    let rows: Vec<(String, ReportedBias)> = config
        .network
        .indexed_radars()
        .flat_map(|(i, rc)| {
            let ssr: Option<&RadarEstimate> = usable(i);
            let psr = config.network.psr_channel(i).and_then(usable);
            reported_by
                .get(i.index())
                .into_iter()
                .flatten()
                .map(move |x| (rc.id.clone(), reported(x, ssr, psr)))
        })
        .collect();
    html! {
        h2 { "Other systems' CAT063" }
        table #reported {
            thead { tr {
                th { "radar" } th { "system" } th { "status" }
                th { "SSR range bias NM" } th { "SSR range gain" } th { "SSR azimuth bias °" }
                th { "time bias ms" } th { "PSR range bias NM" } th { "PSR azimuth bias °" }
            } }
            tbody {
                @for (radar, b) in &rows {
                    @let (d, p) = (&b.difference, &b.psr_difference);
                    tr data-radar=(radar) {
                        td { (radar) }
                        td { (b.system_sac) "/" (b.system_sic) }
                        td { (b.status.unwrap_or("–")) }
                        td.num { (cell(b.ssr_range_bias_nm, d.range_bias_nm, d.range_bias_sigmas, 4)) }
                        td.num { (cell(b.ssr_range_gain, d.range_gain, d.range_gain_sigmas, 6)) }
                        td.num { (cell(b.ssr_azimuth_bias_deg, d.azimuth_bias_deg, d.azimuth_bias_sigmas, 4)) }
                        td.num { (cell(b.time_bias_ms, d.time_bias_ms, d.time_bias_sigmas, 0)) }
                        td.num { (cell(b.psr_range_bias_nm, p.range_bias_nm, p.range_bias_sigmas, 4)) }
                        td.num { (cell(b.psr_azimuth_bias_deg, p.azimuth_bias_deg, p.azimuth_bias_sigmas, 4)) }
                    }
                }
            }
        }
        p.note {
            "Each system's latest record of each radar. Δ: reported minus gridlock's newest accepted estimate (the radar's for the SSR items, its primary channel's for the PSR items), in the reported unit and in gridlock's sigmas; – where either has no value. Shown, never used to correct."
        }
    }
}

/// `value (Δ difference, z σ)`, or what there is of it.
fn cell(value: Option<f64>, difference: Option<f64>, sigmas: Option<f64>, prec: usize) -> String {
    let Some(v) = value else {
        return "–".into();
    };
    match (difference, sigmas) {
        (Some(d), Some(z)) => format!("{v:.prec$} (Δ {d:+.prec$}, {z:+.1}σ)"),
        (Some(d), None) => format!("{v:.prec$} (Δ {d:+.prec$})"),
        _ => format!("{v:.prec$}"),
    }
}

#[cfg(test)]
mod tests {
    use super::cell;

    #[test]
    fn a_cell_says_what_there_is() {
        assert_eq!(cell(None, Some(1.0), Some(2.0), 2), "–");
        assert_eq!(cell(Some(0.5), None, None, 2), "0.50");
        assert_eq!(
            cell(Some(0.5), Some(-0.01), Some(-1.26), 2),
            "0.50 (Δ -0.01, -1.3σ)"
        );
    }
}
