//! The report's figures, drawn with plotters as inline SVG: the network map and
//! registration graph, the split distance over the runs, a parameter's history with its
//! ±σ band, a link's residual histogram.

use maud::{Markup, PreEscaped, html};
use plotters::prelude::*;

use crate::config::Config;
use crate::registration::{RESIDUAL_HISTOGRAM_HALF, ResidualSummary};
use crate::storage::{RunRecord, StoredEstimate};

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

pub(super) fn network_map(
    config: &Config,
    latest: &[Option<&StoredEstimate>],
) -> Result<Markup, String> {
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
            let Some(against) = e.and_then(|e| e.estimate.reference.as_deref()) else {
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
                Some(e) => format!("{} ({})", r.id, e.estimate.status.as_str()),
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
    Ok(html! {
        figure #map {
            (PreEscaped(svg))
            figcaption { "Sites (triangles), coverage (circles), and the registration graph: each line joins a radar to the one it was registered against in the newest run." }
        }
    })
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

pub(super) fn split_chart(runs: &[RunRecord]) -> Result<Markup, String> {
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
        return Ok(html! {
            p.note #split { "No run recorded a split distance (offline estimates and runs without a target seen by two radars have none)." }
        });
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
    Ok(html! {
        figure #split {
            (PreEscaped(svg))
            figcaption { "Median distance between radars' time-aligned positions of the same target over the last two minutes of data at each run, raw and with that run's corrections." }
        }
    })
}

pub(super) fn history_chart(name: &str, points: &[(f64, f64, f64)]) -> Result<Markup, String> {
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
    Ok(html! { figure.history data-param=(name) { (PreEscaped(svg)) } })
}

/// A radar's whitened residual components against the standard normal density.
pub(super) fn residual_histogram(
    radar: &str,
    against: &str,
    r: &ResidualSummary,
) -> Result<Markup, String> {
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
    Ok(html! { figure.residuals data-radar=(radar) { (PreEscaped(svg)) } })
}
