//! Registration speed: one pairwise estimate over 100 000 pairs, and a 50-radar network
//! with about 1 000 000 plots. `cargo bench --bench registration`.

use criterion::{Criterion, criterion_group, criterion_main};
use gridlock::alignment::Observations;
use gridlock::config::{Config, Mode};
use gridlock::registration::register;
use gridlock::simulate::Scenario;

/// A flat network scenario: radars on a grid, straight routes criss-crossing it.
fn network(radars: &[(f64, f64)], targets: usize, extent_m: f64, duration_s: f64) -> String {
    let mut s = format!(
        "[network]\nmaster = \"R0\"\n[registration]\nwindow_s = {duration_s}\n\
         [simulation]\nseed = 9\nduration_s = {duration_s}\n"
    );
    for (i, (x, y)) in radars.iter().enumerate() {
        s += &format!(
            "[[radar]]\nid = \"R{i}\"\nx_m = {x}\ny_m = {y}\nrange_sigma_m = 50.0\nazimuth_sigma_deg = 0.08\n\
             [[simulation.radar]]\nid = \"R{i}\"\nscan_period_s = 4.0\ncoverage_m = 160000.0\n\
             range_offset_m = {}\nazimuth_offset_deg = {}\n",
            (i % 7) as f64 * 100.0 - 300.0,
            (i % 5) as f64 * 0.1 - 0.2
        );
    }
    for t in 0..targets {
        // Deterministic spread of starts and headings over the area.
        let u = (t as f64 * 0.618_034).fract();
        let v = (t as f64 * 0.414_214).fract();
        s += &format!(
            "[[simulation.target]]\nid = \"t{t}\"\nkind = \"turning\"\nturn_rate_deg_s = 0.6\nx_m = {}\ny_m = {}\nheading_deg = {}\nspeed_mps = 230.0\n",
            u * extent_m,
            v * extent_m,
            (t * 137 % 360) as f64
        );
    }
    s
}

fn prepare(text: &str) -> (Config, Observations) {
    let scenario = Scenario::parse(text, "bench", None).expect("scenario");
    let out = scenario.run();
    let obs = out.observations(&scenario.config.network);
    eprintln!(
        "{} radars, {} plots",
        scenario.config.network.radars.len(),
        out.plots.len()
    );
    (scenario.config, obs)
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("registration");
    group.sample_size(10);

    // Two radars 60 km apart, every target in common coverage: ~100 000 pairs for B.
    let pairwise = network(&[(0.0, 0.0), (60_000.0, 0.0)], 110, 60_000.0, 3600.0);
    // The same scenario for scripts/lsrm_numpy.py (`gridlock simulate` it).
    if let Ok(path) = std::env::var("GRIDLOCK_BENCH_DUMP") {
        std::fs::write(path, &pairwise).unwrap();
    }
    let (config, obs) = prepare(&pairwise);
    let pairs = register(&config.network, &obs, Mode::Sequential, None).estimates[1].pairs;
    eprintln!("pairwise: {pairs} pairs");
    group.bench_function(format!("pairwise_{pairs}_pairs"), |b| {
        b.iter(|| register(&config.network, &obs, Mode::Sequential, None))
    });

    // 50 radars on a 100 km grid.
    let sites: Vec<(f64, f64)> = (0..50)
        .map(|i| ((i % 10) as f64 * 100_000.0, (i / 10) as f64 * 100_000.0))
        .collect();
    let (config, obs) = prepare(&network(&sites, 900, 1_000_000.0, 1500.0));
    let plots: usize = obs.radars.iter().map(|r| r.len()).sum();
    group.bench_function(format!("network_50_radars_{plots}_plots"), |b| {
        b.iter(|| register(&config.network, &obs, Mode::Sequential, None))
    });

    // The continental scenario: 25 radars on a 150 km grid, every one anchored where it
    // sees ADS-B (10 % of the aircraft), both modes.
    let text = std::fs::read_to_string("config/scenarios/continental-25.toml").expect("scenario");
    let (config, obs) = prepare(&text);
    let plots: usize = obs.radars.iter().map(|r| r.len()).sum();
    for mode in [Mode::Sequential, Mode::Joint] {
        group.bench_function(
            format!("continental_25_radars_{plots}_plots_{mode:?}"),
            |b| b.iter(|| register(&config.network, &obs, mode, None)),
        );
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
