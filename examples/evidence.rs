//! The measured evidence behind docs/ESTIMATOR.md: Monte Carlo efficiency against the
//! Cramér-Rao bound, the seed's Table 1 behaviour, five-radar consistency, and the
//! wgs84-versus-flat comparison. Run with
//! `cargo run --release --example evidence -- <efficiency|table1|consistency|frames> [--runs N]`.

use std::path::Path;

use gridlock::config::{Mode, Weighting};
use gridlock::domain::params::{BiasVector, Param};
use gridlock::registration::lsrm::{Link, Problem, Source};
use gridlock::registration::{Status, register};
use gridlock::simulate::Scenario;

mod support;
use support::{flag, scenario};

/// `name`'s value, which the subcommand needs.
fn required(name: &str) -> String {
    flag(name).unwrap_or_else(|| panic!("{name} is needed"))
}

/// Whether `name` is on the command line.
fn has(name: &str) -> bool {
    std::env::args().any(|a| a == name)
}

/// `--joint` or not.
fn mode_arg() -> Mode {
    if has("--joint") {
        Mode::Joint
    } else {
        Mode::Sequential
    }
}

fn runs_arg(default: u64) -> u64 {
    flag("--runs")
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// RMSE of each parameter of B over Monte Carlo runs, against the CRB, weighted and
/// unweighted, on the two-radar scenario sampled at common instants (the seed's T_i).
fn efficiency(runs: u64) {
    let mut s = scenario("two-radar");
    s.simulation.synchronous_period_s = Some(4.0);
    let b = s.config.network.radar_index("B").unwrap();
    let truth = s.run().truth;
    let true_bias = truth.radars["B"].to_internal();
    // The bound: information at the truth from noise-free plots.
    let crb = {
        let mut exact = s.clone();
        exact.simulation.noise = false;
        let out = exact.run();
        let obs = out.observations(&s.config.network);
        let problem = Problem::new(
            &s.config.network,
            &obs,
            vec![Link {
                subject: b,
                reference: Source::Radar(0),
            }],
            &[b],
            Weighting::Covariance,
        );
        let mut params = vec![BiasVector::zeros(); 2];
        params[b] = true_bias;
        problem
            .information(&params)
            .try_inverse()
            .expect("invertible")
    };
    let mut unweighted_cfg = s.config.clone();
    unweighted_cfg.network.registration.weighting = Weighting::Unweighted;
    let params: Vec<Param> = s.config.network.radars[b].estimate.params().collect();
    let mut sq = [vec![0.0; params.len()], vec![0.0; params.len()]];
    let mut sigma_sum = vec![0.0; params.len()];
    let mut accepted = 0;
    for run in 0..runs {
        let out = s.run_seeded(1000 + run);
        let obs = out.observations(&s.config.network);
        for (k, cfg) in [&s.config, &unweighted_cfg].into_iter().enumerate() {
            let est = &register(&cfg.network, &obs, Mode::Sequential, None).estimates[b];
            if k == 0 && est.status == Status::Accepted {
                accepted += 1;
            }
            for (i, e) in out.truth.compare(est).iter().enumerate() {
                sq[k][i] += e.error().powi(2);
                if k == 0 {
                    sigma_sum[i] += e.sigma;
                }
            }
        }
    }
    println!("two-radar, synchronous sampling, {runs} runs, {accepted} accepted (weighted)\n");
    println!(
        "| parameter | truth | CRB σ | weighted RMSE | RMSE/CRB | mean reported σ | unweighted RMSE | RMSE/CRB |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (i, p) in params.iter().enumerate() {
        let bound = crb[(i, i)].sqrt() * p.to_edge();
        let w = (sq[0][i] / runs as f64).sqrt();
        let u = (sq[1][i] / runs as f64).sqrt();
        println!(
            "| {} | {} | {:.4} | {:.4} | {:.3} | {:.4} | {:.4} | {:.3} |",
            p.name(),
            truth.radars["B"].get(*p),
            bound,
            w,
            w / bound,
            sigma_sum[i] / runs as f64,
            u,
            u / bound
        );
    }
}

/// The seed's Table 1: one straight route, 7 to 31 plots per radar.
fn table1() {
    let mut s = scenario("two-radar");
    s.simulation.synchronous_period_s = Some(10.0);
    s.simulation.target.retain(|t| t.id == "r1");
    s.config.network.registration.min_pairs = 5;
    let b = s.config.network.radar_index("B").unwrap();
    let out = s.run();
    println!("one straight route (r1), B against A, plots sampled every 10 s\n");
    println!(
        "| plots | status | range_offset_m | azimuth_offset_deg | site_east_m | site_north_m | condition |"
    );
    println!("|---|---|---|---|---|---|---|");
    for n in [7usize, 11, 15, 21, 31, 61, 101] {
        let mut cut = out.clone();
        let mut seen = [0usize; 2];
        cut.plots.retain(|p| {
            seen[p.radar.index()] += 1;
            seen[p.radar.index()] <= n
        });
        let obs = cut.observations(&s.config.network);
        let e = &register(&s.config.network, &obs, Mode::Sequential, None).estimates[b];
        let cell = |p: Param| match e.params.get(p).zip(e.sigma.get(p)) {
            Some((v, s)) => format!("{v:.3} ± {s:.3}"),
            None => "-".into(),
        };
        println!(
            "| {n} | {} | {} | {} | {} | {} | {:.0} |",
            e.status.as_str(),
            cell(Param::RangeOffset),
            cell(Param::AzimuthOffset),
            cell(Param::SiteEast),
            cell(Param::SiteNorth),
            e.condition.unwrap_or(f64::INFINITY)
        );
    }
    println!(
        "\ntruth: range_offset_m 800, azimuth_offset_deg 0.25, site_east_m 150, site_north_m -120"
    );
}

/// Normalised errors (error / reported σ) on the five-radar scenario.
fn consistency(runs: u64, mode: Mode) {
    let s = scenario("five-radar");
    let n = s.config.network.radars.len();
    let mut sum_sq = vec![[0.0; 6]; n];
    let mut count = vec![[0usize; 6]; n];
    let (mut total, mut beyond, mut accepted_runs) = (0usize, 0usize, vec![0usize; n]);
    for run in 0..runs {
        let out = s.run_seeded(5000 + run);
        let obs = out.observations(&s.config.network);
        for (r, est) in register(&s.config.network, &obs, mode, None)
            .estimates
            .iter()
            .enumerate()
        {
            if est.status != Status::Accepted {
                continue;
            }
            accepted_runs[r] += 1;
            for e in out.truth.compare(est) {
                let z = e.normalized();
                sum_sq[r][e.param.slot()] += z * z;
                count[r][e.param.slot()] += 1;
                total += 1;
                beyond += usize::from(z.abs() > 3.5);
            }
        }
    }
    println!("five-radar, {mode:?}, {runs} runs\n");
    println!(
        "| radar | accepted | RMS z range_offset | RMS z azimuth_offset | RMS z site_east | RMS z site_north |"
    );
    println!("|---|---|---|---|---|---|");
    for r in 0..n {
        let z = |p: Param| {
            let c = count[r][p.slot()];
            if c == 0 {
                "-".to_string()
            } else {
                format!("{:.3}", (sum_sq[r][p.slot()] / c as f64).sqrt())
            }
        };
        println!(
            "| {} | {}/{runs} | {} | {} | {} | {} |",
            s.config.network.radars[r].id,
            accepted_runs[r],
            z(Param::RangeOffset),
            z(Param::AzimuthOffset),
            z(Param::SiteEast),
            z(Param::SiteNorth)
        );
    }
    println!(
        "\n{beyond} of {total} accepted parameter estimates beyond 3.5 σ ({:.3} %)",
        100.0 * beyond as f64 / total.max(1) as f64
    );
}

/// The wgs84 scenario estimated in its own frame and in a flat plane.
fn frames() {
    let s = scenario("wgs84-paris");
    let out = s.run();
    let (flat, flat_out) = gridlock::simulate::flat_equivalent(&s.config.network, &out);
    println!("wgs84-paris: the same plots, estimated in the wgs84 frame and in the flat plane\n");
    println!(
        "| frame | radar | status | chi2/dof | max abs(error)/σ | range_offset error m | azimuth_offset error deg |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, network, out) in [
        ("wgs84", &s.config.network, &out),
        ("flat", &flat, &flat_out),
    ] {
        let obs = out.observations(network);
        for est in register(network, &obs, Mode::Sequential, None).estimates {
            let errs = out.truth.compare(&est);
            let worst = errs
                .iter()
                .map(|e| e.normalized().abs())
                .fold(0.0, f64::max);
            let err = |p: Param| {
                errs.iter()
                    .find(|e| e.param == p)
                    .map_or(0.0, |e| e.error())
            };
            println!(
                "| {name} | {} | {} | {:.2} | {:.1} | {:.1} | {:.4} |",
                est.radar,
                est.status.as_str(),
                est.chi2_per_dof.unwrap_or(f64::NAN),
                worst,
                err(Param::RangeOffset),
                err(Param::AzimuthOffset)
            );
        }
    }
}

/// A bias step (or ramp) on radar B, replayed as the service runs: the delay from the
/// change to its first event, and the events outside a change (false alarms).
fn changes(name: &str, runs: u64, ramp_s: f64, step_m: f64) {
    let (s, replay) = support::changes::scenario(name, ramp_s, step_m);
    let f = support::changes::measure(&s, &replay, runs, ramp_s, step_m);
    let q = |at: f64| gridlock::domain::percentile(&f.delays_s, at).unwrap_or(f64::NAN);
    println!(
        "{name}, B range offset +{step_m} m at {} s (ramp {ramp_s} s), window {} s, a run every {} s, threshold {} sigmas, {runs} runs\n",
        replay.at_s,
        replay.window_s,
        replay.every_s,
        s.config.network.registration.bias_change_sigmas
    );
    println!(
        "| detected | delay min / median / max | false alarms before the step | other events after it | comparisons | beyond 3.5σ, windows not straddling the change |"
    );
    println!("|---|---|---|---|---|---|");
    println!(
        "| {}/{runs} | {:.0} / {:.0} / {:.0} s | {} | {} | {} | {}/{} |",
        runs as usize - f.missed,
        q(0.0),
        q(0.5),
        q(1.0),
        f.false_alarms,
        f.knock_on,
        f.compared,
        f.clean_beyond,
        f.clean_total
    );
}

/// Accuracy and consistency of one realism case over Monte Carlo runs, with the
/// association's figures: estimated and measured mis-association rates.
fn realism(name: &str, case: &str, runs: u64, mode: Mode) {
    let f = support::realism::measure(&scenario(name), case, runs, mode);
    let rate = |x: f64, of: usize| {
        if of == 0 {
            "-".to_string()
        } else {
            format!("{:.2} %", 100.0 * x / of as f64)
        }
    };
    if has("--kept") {
        let mut kept = f.kept.clone();
        kept.sort_by(f64::total_cmp);
        let k = |at: f64| {
            gridlock::domain::percentile(&kept, at)
                .map_or("-".into(), |x| format!("{:.1} %", 100.0 * x))
        };
        println!(
            "| {name} | {case} | {mode:?} | {runs} | {} | {} / {} / {} | {}/{} | {} | {:.3} | {}/{} ({} relative) |",
            kept.len(),
            k(0.0),
            k(0.1),
            k(0.5),
            f.beyond_4_5,
            f.total,
            rate(f.wrong as f64, f.assigned),
            f.rms_z(),
            f.accepted,
            f.estimates,
            f.relative,
        );
        return;
    }
    let q = |at: f64| gridlock::domain::percentile(&f.noise_errors, at);
    println!(
        "| {name} | {case} | {mode:?} | {runs} | {}/{} ({} relative) | {:.3} | {}/{} | {} | {} | {} | {} | {} |",
        f.accepted,
        f.estimates,
        f.relative,
        f.rms_z(),
        f.beyond,
        f.total,
        rate(f.gated_pairs as f64, f.identity_pairs + f.gated_pairs),
        f.ambiguous,
        rate(f.expected_wrong, f.gated_pairs),
        rate(f.wrong as f64, f.assigned),
        match (q(0.5), q(1.0)) {
            (Some(m), Some(x)) => format!(
                "{:.1} / {:.1} % (RMS z {:.2})",
                100.0 * m,
                100.0 * x,
                (f.noise_z2 / f.noise_n.max(1) as f64).sqrt()
            ),
            _ => "-".into(),
        },
    );
    if has("--per-param") {
        for p in Param::ALL {
            let x = f.per_param[p.slot()];
            if x.n > 0 {
                println!(
                    "|   | {} | mean abs(error) {:.4} | RMS z {:.3} |",
                    p.name(),
                    x.abs_error / x.n as f64,
                    (x.z2 / x.n as f64).sqrt()
                );
            }
        }
    }
}

/// Resident and peak resident memory of this process, bytes.
fn memory() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<u64>().ok())
            .map_or(0, |kib| kib * 1024)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

/// Resets the peak resident memory (VmHWM) to the current, so a later [`memory`] gives
/// the peak of what ran in between.
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// A registration run as the service makes it, over a full buffer: the plots and
/// references of `dir` (as `gridlock simulate --out` writes them) read line by line
/// into the service's own buffer, then snapshot, observations and registration, timed,
/// with the buffer's resident memory per plot and the run's peak over it.
fn speed(config_path: &str, dir: &str, mode: Mode, runs: u64) {
    use gridlock::alignment::buffer::Buffer;
    use gridlock::ingest::parse::Parser;
    use std::io::BufRead;
    let config = gridlock::config::Config::load(Path::new(config_path)).expect("config");
    let parser = Parser::new(&config);
    let (rss_empty, _) = memory();
    let mut buffer = Buffer::new(&config.network);
    let lines = |name: &str| {
        let file = std::fs::File::open(Path::new(dir).join(name)).expect("input");
        std::io::BufReader::new(file).lines().map(Result::unwrap)
    };
    let mut batch = Vec::new();
    for line in lines("plots.ndjson") {
        let p = parser.plot(&line).expect("plot");
        buffer.advance(Some(p.time_s));
        batch.push(p);
        if batch.len() == 10_000 {
            buffer.push_plots(std::mem::take(&mut batch));
        }
    }
    buffer.push_plots(batch);
    let refs: Vec<_> = lines("reference.ndjson")
        .map(|l| parser.reference(&l).expect("reference"))
        .collect();
    buffer.push_references(refs);
    let (rss_full, _) = memory();
    let plots = buffer.len();
    println!(
        "{plots} plots, {} references buffered: {:.1} B resident per buffered plot",
        buffer.reference_len(),
        (rss_full - rss_empty) as f64 / plots as f64
    );
    for run in 0..runs {
        // Peak from here on (Linux: writing 5 to clear_refs resets VmHWM).
        let _ = std::fs::write("/proc/self/clear_refs", "5");
        let started = std::time::Instant::now();
        let snapshot = buffer.snapshot();
        let obs = snapshot.observations(&config.network);
        let collected = started.elapsed();
        let solution = gridlock::registration::register_network(
            &config.network,
            &obs,
            mode,
            None,
            &gridlock::registration::initial_priors(&config.network),
        );
        let total = started.elapsed();
        drop(obs);
        drop(snapshot);
        let (_, peak) = memory();
        let accepted = solution
            .estimates
            .iter()
            .filter(|e| e.status == Status::Accepted)
            .count();
        println!(
            "run {run}: {:.2} s ({:.2} s snapshot and observations, {:.2} s registration), {accepted}/{} accepted, peak {:.0} B per plot over the buffer",
            total.as_secs_f64(),
            collected.as_secs_f64(),
            (total - collected).as_secs_f64(),
            solution.estimates.len(),
            peak.saturating_sub(rss_full) as f64 / plots as f64
        );
    }
}

/// What `evidence continental` varies: the scenario file and its overrides.
struct ContinentalArgs {
    path: String,
    mode: Mode,
    anchors: Option<String>,
    anchor_neighbours: Option<i64>,
    grid: Vec<(&'static str, Option<f64>)>,
}

impl ContinentalArgs {
    fn from_command_line() -> ContinentalArgs {
        let number = |name: &str| flag(name).and_then(|v| v.parse::<f64>().ok());
        ContinentalArgs {
            path: flag("--scenario")
                .unwrap_or_else(|| "config/scenarios/continental-25.toml".into()),
            mode: mode_arg(),
            anchors: flag("--anchors"),
            anchor_neighbours: number("--anchor-neighbours").map(|k| k as i64),
            grid: vec![
                ("rows", number("--rows")),
                ("cols", number("--cols")),
                ("adsb_share", number("--adsb")),
                ("aircraft_per_radar", number("--aircraft")),
            ],
        }
    }

    /// The scenario with the overrides, its grid's column count and ADS-B share.
    fn scenario(&self) -> (toml::Table, usize, f64) {
        let text = std::fs::read_to_string(&self.path).expect("scenario file");
        let mut table: toml::Table = text.parse().expect("scenario TOML");
        let sim = table["simulation"].as_table_mut().expect("[simulation]");
        let g = sim["grid"].as_table_mut().expect("[simulation.grid]");
        for (key, value) in &self.grid {
            if let Some(v) = value {
                let v = match *key {
                    "rows" | "cols" => toml::Value::Integer(*v as i64),
                    _ => toml::Value::Float(*v),
                };
                g.insert(key.to_string(), v);
            }
        }
        let cols = g["cols"].as_integer().unwrap() as usize;
        let adsb = g["adsb_share"].as_float().unwrap();
        let registration = table
            .entry("registration")
            .or_insert_with(|| toml::Value::Table(Default::default()))
            .as_table_mut()
            .expect("[registration]");
        if let Some(a) = &self.anchors {
            registration.insert("anchors".into(), a.as_str().into());
        }
        if let Some(k) = self.anchor_neighbours {
            registration.insert("anchor_neighbours".into(), k.into());
        }
        (table, cols, adsb)
    }
}

/// One continental run's figures, as its own process reports them.
#[derive(serde::Serialize, serde::Deserialize)]
struct RunFigures {
    plots: usize,
    seconds: f64,
    /// Resident memory with the observations held, and its peak while registering.
    held_bytes: u64,
    peak_bytes: u64,
    radars: usize,
    accepted: usize,
    relative: usize,
    /// (estimate − truth)/σ of every parameter of the accepted absolute estimates.
    z: Vec<f64>,
    sites: Vec<RingSite>,
}

/// An accepted absolute estimate's site error and its ring: the Chebyshev distance in
/// the grid from the master G0.
#[derive(serde::Serialize, serde::Deserialize)]
struct RingSite {
    ring: usize,
    error_m: f64,
}

/// Run `run` (seed 1000 + run) of `evidence continental`, simulated and written to
/// `dir` as `gridlock simulate --out` writes it.
fn continental_simulate(args: &ContinentalArgs, run: u64, dir: &Path) {
    let (mut table, _, _) = args.scenario();
    table["simulation"]
        .as_table_mut()
        .unwrap()
        .insert("seed".into(), toml::Value::Integer(1000 + run as i64));
    let s = Scenario::parse(&toml::to_string(&table).unwrap(), &args.path, None).expect("scenario");
    let out = s.run();
    gridlock::cli::write_output(&s, &out, dir).expect("simulation files");
}

/// One continental run registered in this process from the files in `dir`, read line by
/// line into the observations (as the service's buffer would hold them, no list of
/// plots), so the memory figures are the observations' and the registration's.
fn continental_run(mode: Mode, cols: usize, dir: &Path) -> RunFigures {
    use gridlock::domain::Datum;
    use gridlock::ingest::parse::Parser;
    use gridlock::registration::{initial_priors, register_network};
    use std::io::BufRead;
    let config = gridlock::config::Config::load(&dir.join("config.toml")).expect("config");
    let truth: gridlock::simulate::Truth =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).expect("truth"))
            .expect("truth.json");
    let parser = Parser::new(&config);
    let lines = |name: &str| {
        let file = std::fs::File::open(dir.join(name)).expect("input");
        std::io::BufReader::new(file).lines().map(Result::unwrap)
    };
    let mut builder = gridlock::alignment::ObservationsBuilder::new(config.network.radars.len())
        .heights(&config.network);
    let mut plots = 0;
    for line in lines("plots.ndjson") {
        builder.plot(&parser.plot(&line).expect("plot"));
        plots += 1;
    }
    for line in lines("reference.ndjson") {
        builder.reference(&parser.reference(&line).expect("reference"));
    }
    let obs = builder.finish(config.network.registration.window_s);
    let held_bytes = memory().0;
    reset_peak();
    let started = std::time::Instant::now();
    let solution = register_network(
        &config.network,
        &obs,
        mode,
        None,
        &initial_priors(&config.network),
    );
    let seconds = started.elapsed().as_secs_f64();
    let peak_bytes = memory().1;
    let mut figures = RunFigures {
        plots,
        seconds,
        held_bytes,
        peak_bytes,
        radars: 0,
        accepted: 0,
        relative: 0,
        z: Vec::new(),
        sites: Vec::new(),
    };
    for (i, e) in solution.estimates.iter().enumerate() {
        figures.radars += 1;
        if e.status != Status::Accepted {
            if std::env::args().any(|a| a == "--verbose") {
                let p = e.integrity.as_ref().and_then(|t| t.protection.as_ref());
                eprintln!(
                    "not accepted: {} {:?} excluded {:?} alarm {:?}",
                    e.radar,
                    e.status,
                    e.integrity.as_ref().and_then(|t| t.excluded),
                    p.map(|p| (&p.source, p.separation_chi2, p.separation_limit))
                );
            }
            continue;
        }
        figures.accepted += 1;
        if e.datum != Some(Datum::Absolute) {
            figures.relative += 1;
            continue;
        }
        let errors = truth.compare(e);
        figures.z.extend(errors.iter().map(|x| x.normalized()));
        let of = |p: Param| {
            errors
                .iter()
                .find(|x| x.param == p)
                .map_or(0.0, |x| x.error())
        };
        figures.sites.push(RingSite {
            ring: (i / cols).max(i % cols),
            error_m: of(Param::SiteEast).hypot(of(Param::SiteNorth)),
        });
    }
    figures
}

/// A continental network (`[simulation.grid]`), Monte Carlo: each run a new network
/// (sites, biases, traffic: the seed changes them all), registered in `mode`, every
/// accepted absolute estimate against the truth. Prints one table row. Each run is
/// simulated here and registered in a child process of its own (this program's
/// `continental-run`) that reads the simulator's files: its memory figures are its own,
/// not what the simulator or an earlier run freed and the allocator kept.
fn continental(args: &ContinentalArgs, runs: u64) {
    let (_, _, adsb) = args.scenario();
    let mut z_all = Vec::new();
    let mut run_rms = Vec::new();
    let mut site_by_ring: std::collections::BTreeMap<usize, Vec<f64>> = Default::default();
    let (mut plots, mut seconds, mut radars, mut accepted, mut relative) = (0, 0.0, 0, 0, 0);
    let (mut held, mut peak) = (0u64, 0u64);
    let (_, cols, _) = args.scenario();
    let verbose = std::env::args().any(|a| a == "--verbose");
    let first: u64 = flag("--first").and_then(|v| v.parse().ok()).unwrap_or(0);
    for run in first..first + runs {
        if verbose {
            eprintln!("run {run} (seed {})", 1000 + run);
        }
        let dir = std::env::temp_dir().join(format!("gridlock-continental-{}", std::process::id()));
        continental_simulate(args, run, &dir);
        let output = std::process::Command::new(std::env::current_exe().expect("own path"))
            .arg("continental-run")
            .args(["--dir", dir.to_str().expect("a UTF-8 temporary directory")])
            .args(["--cols", &cols.to_string()])
            .args(matches!(args.mode, Mode::Joint).then_some("--joint"))
            .args(std::env::args().find(|a| a == "--verbose"))
            .stderr(std::process::Stdio::inherit())
            .output()
            .expect("continental-run");
        let _ = std::fs::remove_dir_all(&dir);
        assert!(output.status.success(), "continental-run {run} failed");
        let f: RunFigures = serde_json::from_slice(&output.stdout).expect("run figures");
        plots += f.plots;
        seconds += f.seconds;
        held = held.max(f.held_bytes);
        peak = peak.max(f.peak_bytes);
        radars += f.radars;
        accepted += f.accepted;
        relative += f.relative;
        for s in f.sites {
            site_by_ring.entry(s.ring).or_default().push(s.error_m);
        }
        let rms = (f.z.iter().map(|z| z * z).sum::<f64>() / f.z.len().max(1) as f64).sqrt();
        run_rms.push(rms);
        z_all.extend(f.z);
    }
    let rms = (z_all.iter().map(|z| z * z).sum::<f64>() / z_all.len().max(1) as f64).sqrt();
    let beyond = z_all.iter().filter(|z| z.abs() > 3.5).count();
    let median = |v: &[f64]| {
        let mut sorted = v.to_vec();
        sorted.sort_by(f64::total_cmp);
        gridlock::domain::percentile(&sorted, 0.5).unwrap_or(f64::NAN)
    };
    let lo = run_rms.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = run_rms.iter().copied().fold(0.0, f64::max);
    let near = site_by_ring.get(&1).map_or(f64::NAN, |v| median(v));
    let far: Vec<f64> = site_by_ring
        .range(8..)
        .flat_map(|(_, v)| v.iter().copied())
        .collect();
    let far = if far.is_empty() {
        "–".to_string()
    } else {
        format!("{:.1}", median(&far))
    };
    let all: Vec<f64> = site_by_ring.values().flatten().copied().collect();
    let all = median(&all);
    println!(
        "| {} | {}{} | {:.0} % | {runs} | {:.2} M | {:.2} s | {:.2} GiB ({:.2} GiB held) | {accepted}/{radars} ({relative} relative) | {rms:.2} ({lo:.2}–{hi:.2}) | {beyond}/{} ({:.2} %) | {all:.1} | {near:.1} | {far} |",
        radars / runs.max(1) as usize,
        match args.mode {
            Mode::Sequential => "sequential",
            Mode::Joint => "joint",
        },
        match (
            args.anchors.as_deref().unwrap_or("every"),
            args.anchor_neighbours
        ) {
            ("every", None) => String::new(),
            ("every", Some(k)) => format!(", anchor neighbours {k}"),
            (a, _) => format!(", anchors {a}"),
        },
        100.0 * adsb,
        plots as f64 / runs as f64 / 1e6,
        seconds / runs as f64,
        peak as f64 / (1u64 << 30) as f64,
        held as f64 / (1u64 << 30) as f64,
        z_all.len(),
        100.0 * beyond as f64 / z_all.len().max(1) as f64,
    );
    if has("--by-ring") {
        println!(
            "\n| ring | radars | site error median, m | site error RMS, m |\n|---|---|---|---|"
        );
        for (ring, errors) in &site_by_ring {
            let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
            println!(
                "| {ring} | {} | {:.2} | {rms:.2} |",
                errors.len(),
                median(errors)
            );
        }
    }
}

fn main() {
    match std::env::args().nth(1).as_deref() {
        Some("efficiency") => efficiency(runs_arg(1000)),
        Some("table1") => table1(),
        Some("consistency") => consistency(runs_arg(300), mode_arg()),
        Some("frames") => frames(),
        Some("realism") => {
            let value = |name: &str, default: &str| flag(name).unwrap_or_else(|| default.into());
            if has("--header") && has("--kept") {
                println!(
                    "| scenario | case | mode | runs | links | pairs kept: min / 10th pct / median | beyond 4.5σ | mis-association measured | RMS z | accepted |"
                );
                println!("|---|---|---|---|---|---|---|---|---|---|");
            } else if has("--header") {
                println!(
                    "| scenario | case | mode | runs | accepted | RMS z | beyond 3.5σ | pairs by association | ambiguous rejected | mis-association estimated | mis-association measured | range-noise error median / max |"
                );
                println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
            }
            realism(
                &value("--scenario", "five-radar"),
                &value("--case", "plain"),
                runs_arg(20),
                mode_arg(),
            )
        }
        Some("speed") => speed(
            &required("--config"),
            &required("--data"),
            mode_arg(),
            runs_arg(3),
        ),
        Some("continental") => {
            if has("--header") {
                println!(
                    "| radars | mode | ADS-B | runs | plots | time | peak RSS while registering (held before) | accepted | RMS z (per run) | beyond 3.5σ | site error all, m | site error ring 1, m | site error rings ≥ 8, m |"
                );
                println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
            }
            continental(&ContinentalArgs::from_command_line(), runs_arg(10))
        }
        // One run of `continental` from the files in --dir, its figures as JSON on stdout.
        Some("continental-run") => {
            let cols = required("--cols").parse().expect("--cols N");
            let figures = continental_run(mode_arg(), cols, Path::new(&required("--dir")));
            println!("{}", serde_json::to_string(&figures).expect("figures"));
        }
        Some("changes") => {
            let number = |name: &str, default: f64| {
                flag(name).and_then(|v| v.parse().ok()).unwrap_or(default)
            };
            let name = flag("--scenario").unwrap_or_else(|| "five-radar".into());
            changes(
                &name,
                runs_arg(10),
                number("--ramp", 0.0),
                number("--step", 80.0),
            )
        }
        _ => eprintln!(
            "usage: evidence <efficiency|table1|consistency|frames|changes|realism|speed|continental> [--runs N] [--ramp S] [--step M] [--scenario NAME --case CASE [--joint] [--header]] [--config FILE --data DIR (speed: gridlock simulate --out DIR)] [--scenario FILE --rows R --cols C --adsb SHARE --aircraft N --anchors every|master [--joint] (continental)]"
        ),
    }
}
