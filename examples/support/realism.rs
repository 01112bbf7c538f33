//! The realism cases of `evidence realism` (what the plots lack or get wrong, and how
//! gridlock is configured) and their Monte Carlo figures against the truth, shared by
//! the example that measures docs/ESTIMATOR.md's table and tests/claims.rs that asserts it.

use std::collections::{BTreeMap, HashMap};

use gridlock::alignment::Observations;
use gridlock::alignment::associate::associate;
use gridlock::config::{Mode, NoiseWeighting};
use gridlock::domain::Datum;
use gridlock::domain::params::Param;
use gridlock::registration::{NetworkSolution, Status, initial_priors, prior_of, register_network};
use gridlock::simulate::Scenario;

/// Applies a case to a scenario: what the plots lack or get wrong, and how gridlock is
/// configured.
pub fn apply(s: &mut Scenario, case: &str) {
    let scale_noise = |s: &mut Scenario, factor: f64, estimated: bool| {
        for (rc, sr) in s
            .config
            .network
            .radars
            .iter_mut()
            .zip(&mut s.simulation.radar)
        {
            sr.range_sigma_m = Some(rc.range_sigma_m);
            sr.azimuth_sigma_deg = Some(rc.azimuth_sigma_rad.to_degrees());
            rc.range_sigma_m *= factor;
            rc.azimuth_sigma_rad *= factor;
            if estimated {
                rc.noise = NoiseWeighting::Estimated;
            }
        }
    };
    let warm_day = |s: &mut Scenario, adsb_baro: bool| {
        let text = format!("temperature_deviation_c = 15.0\nadsb_baro = {adsb_baro}\n");
        s.simulation.atmosphere = Some(toml::from_str(&text).expect("atmosphere"));
    };
    let id = &mut s.simulation.identity;
    match case {
        "plain" => {}
        // (a) half the aircraft without Mode S, two aircraft on each Mode 3/A code.
        "identity" => {
            id.without_mode_s = 0.5;
            id.aircraft_per_code = 2;
        }
        // (a) as above, and no station track numbers: plots chained into tracklets.
        "identity-untracked" => {
            id.without_mode_s = 0.5;
            id.aircraft_per_code = 2;
            id.track_numbers = false;
        }
        // The mix of a real network: 20 % of aircraft Mode S, 70 % Mode 3/A only (two
        // on each code), 10 % without a transponder; with and without track numbers.
        "mix" | "mix-untracked" => {
            id.without_mode_s = 0.8;
            id.primary_aircraft = 0.1;
            id.aircraft_per_code = 2;
            id.track_numbers = case == "mix";
        }
        // Dense traffic amid the mix: parallel approaches 1 and 1.5 km apart, a pair in
        // formation 600 m abreast, a holding stack (four aircraft a quarter turn apart
        // and one 300 m straight above another), consecutive aircraft sharing a code.
        "dense" | "dense-untracked" => {
            id.without_mode_s = 0.8;
            id.primary_aircraft = 0.1;
            id.aircraft_per_code = 2;
            id.track_numbers = case == "dense";
            add_dense_traffic(s);
        }
        // (b) 10 % of plots primary only.
        "primary" => id.primary_only = 0.1,
        "primary-untracked" => {
            id.primary_only = 0.1;
            id.track_numbers = false;
        }
        // (c) flight levels on an ISA+15 day: uncorrected, corrected by the configured
        // temperature, corrected by ADS-B where the aircraft reports it.
        "heights-uncorrected" => warm_day(s, false),
        "heights-configured" => {
            warm_day(s, false);
            s.config.network.atmosphere.temperature_deviation_c = 15.0;
        }
        "heights-adsb" => warm_day(s, true),
        // (d) configured noise twice or half the truth.
        "noise-x2" => scale_noise(s, 2.0, false),
        "noise-x0.5" => scale_noise(s, 0.5, false),
        "noise-x2-estimated" => scale_noise(s, 2.0, true),
        "noise-x0.5-estimated" => scale_noise(s, 0.5, true),
        other => panic!("unknown case {other}"),
    }
}

/// The targets of the `dense` cases, in the five-radar plane, in pairs (each pair on one
/// Mode 3/A code when two aircraft share each).
fn add_dense_traffic(s: &mut Scenario) {
    use gridlock::simulate::TargetSpec;
    let target = |id: &str, x_m: f64, y_m: f64, heading_deg: f64, speed_mps: f64| TargetSpec {
        id: id.into(),
        kind: "straight".into(),
        x_m,
        y_m,
        heading_deg,
        speed_mps,
        altitude_m: 1500.0,
        turn_rate_deg_s: 0.0,
        start_s: 0.0,
        end_s: None,
    };
    let holding = |id: &str, altitude_m: f64, start_s: f64| TargetSpec {
        kind: "turning".into(),
        altitude_m,
        turn_rate_deg_s: 1.5,
        start_s,
        ..target(id, 60_000.0, 50_000.0, 0.0, 110.0)
    };
    let list = &mut s.simulation.target;
    if list.len() % 2 == 1 {
        // A distant aircraft on the first pair's code.
        list.push(target("far", 300_000.0, 100_000.0, 180.0, 230.0));
    }
    list.extend([
        target("ils-l", 110_000.0, 40_000.0, 270.0, 75.0),
        target("ils-r", 110_000.0, 41_500.0, 270.0, 75.0),
        target("app-l", 100_000.0, 60_000.0, 270.0, 80.0),
        target("app-r", 100_000.0, 61_000.0, 270.0, 80.0),
        TargetSpec {
            altitude_m: 9000.0,
            ..target("lead", 20_000.0, 20_000.0, 45.0, 220.0)
        },
        TargetSpec {
            altitude_m: 9000.0,
            ..target("wing", 20_424.0, 19_576.0, 45.0, 220.0)
        },
        holding("hold-1", 4000.0, 0.0),
        holding("hold-2", 4300.0, 60.0),
        holding("hold-3", 4600.0, 120.0),
        holding("hold-4", 4900.0, 180.0),
        holding("stack-lo", 5500.0, 0.0),
        holding("stack-hi", 5800.0, 0.0),
    ]);
}

/// Σ |error|, Σ z² and the count of one parameter's accepted absolute estimates.
#[derive(Clone, Copy, Default)]
pub struct ParamFigures {
    pub abs_error: f64,
    pub z2: f64,
    pub n: usize,
}

/// One case's figures over its runs.
#[derive(Default)]
pub struct Figures {
    pub estimates: usize,
    pub accepted: usize,
    /// Accepted against the uncalibrated master, not the truth: not in the z figures.
    pub relative: usize,
    /// z² summed, counted and beyond 3.5 over every accepted absolute parameter.
    pub z2: f64,
    pub total: usize,
    pub beyond: usize,
    /// By parameter slot.
    pub per_param: [ParamFigures; Param::ALL.len()],
    pub identity_pairs: usize,
    pub gated_pairs: usize,
    pub ambiguous: usize,
    /// Mis-associations the estimates expect (their rate times their gated pairs).
    pub expected_wrong: f64,
    /// Associated plots, and those counted against the simulator's truth as another
    /// aircraft's.
    pub assigned: usize,
    pub wrong: usize,
    /// |range-noise estimate / truth − 1| of every estimate with one.
    pub noise_errors: Vec<f64>,
    /// Σ z² and count of the noise estimates (range and azimuth) against the truth.
    pub noise_z2: f64,
    pub noise_n: usize,
    /// Per radar and run with pairs when every aircraft has its address: the share of
    /// those pairs its link keeps here.
    pub kept: Vec<f64>,
    /// Accepted absolute parameters beyond 4.5 σ.
    pub beyond_4_5: usize,
}

impl Figures {
    pub fn rms_z(&self) -> f64 {
        (self.z2 / self.total.max(1) as f64).sqrt()
    }
}

/// `runs` Monte Carlo runs (seeds `7000 + run`) of `case` on `base` in `mode`.
pub fn measure(base: &Scenario, case: &str, runs: u64, mode: Mode) -> Figures {
    let mut s = base.clone();
    apply(&mut s, case);
    let mut f = Figures::default();
    for run in 0..runs {
        let seed = 7000 + run;
        let out = s.run_seeded(seed);
        let obs = out.observations(&s.config.network);
        let solution = register_network(
            &s.config.network,
            &obs,
            mode,
            None,
            &initial_priors(&s.config.network),
        );
        for (est, sr) in solution.estimates.iter().zip(&s.simulation.radar) {
            f.estimates += 1;
            if let Some(a) = est.association {
                f.identity_pairs += a.identity_pairs;
                f.gated_pairs += a.gated_pairs;
                f.ambiguous += a.ambiguous_rejected;
                f.expected_wrong += a.misassociation_rate.unwrap_or(0.0) * a.gated_pairs as f64;
            }
            if let (Some(n), Some(se)) = (est.noise, est.noise_sigma) {
                let rc = &base.config.network.radars
                    [s.config.network.radar_index(&est.radar).expect("radar")];
                let truth = sr.range_sigma_m.unwrap_or(rc.range_sigma_m);
                f.noise_errors.push((n.range_sigma_m / truth - 1.0).abs());
                let truth_az = sr
                    .azimuth_sigma_deg
                    .unwrap_or(rc.azimuth_sigma_rad.to_degrees());
                f.noise_z2 += ((n.range_sigma_m - truth) / se.range_sigma_m).powi(2)
                    + ((n.azimuth_sigma_deg - truth_az) / se.azimuth_sigma_deg).powi(2);
                f.noise_n += 2;
            }
            if est.status != Status::Accepted {
                continue;
            }
            f.accepted += 1;
            if est.datum != Some(Datum::Absolute) {
                f.relative += 1;
                continue;
            }
            for e in out.truth.compare(est) {
                let z = e.normalized();
                f.z2 += z * z;
                f.total += 1;
                f.beyond += usize::from(z.abs() > 3.5);
                f.beyond_4_5 += usize::from(z.abs() > 4.5);
                let p = &mut f.per_param[e.param.slot()];
                p.abs_error += e.error().abs();
                p.z2 += z * z;
                p.n += 1;
            }
        }
        if obs.has_anonymous() {
            let (assigned, wrong) = misassociated(&s, seed, &obs, &solution);
            f.assigned += assigned;
            f.wrong += wrong;
            f.kept.extend(kept(&s, seed, mode, &out, &solution));
        }
    }
    f.noise_errors.sort_by(f64::total_cmp);
    f
}

/// Each radar's pairs against those of the same seed with every identity (and the same
/// reference aircraft), where that twin run accepts the radar.
fn kept(
    s: &Scenario,
    seed: u64,
    mode: Mode,
    out: &gridlock::simulate::SimOutput,
    solution: &NetworkSolution,
) -> Vec<f64> {
    let mut twin = s.clone();
    twin.simulation.identity = Default::default();
    let mut targets: Vec<String> = out
        .references
        .iter()
        .map(|r| r.target.to_string())
        .collect();
    targets.sort();
    targets.dedup();
    if targets.is_empty() {
        twin.simulation.reference = None;
    } else if let Some(spec) = &mut twin.simulation.reference {
        spec.targets = targets;
        spec.count = None;
    }
    let out = twin.run_seeded(seed);
    let full = register_network(
        &twin.config.network,
        &out.observations(&twin.config.network),
        mode,
        None,
        &initial_priors(&twin.config.network),
    );
    full.estimates
        .iter()
        .zip(&solution.estimates)
        .filter(|(f, _)| f.status == Status::Accepted && f.pairs > 0)
        .map(|(f, e)| e.pairs as f64 / f.pairs as f64)
        .collect()
}

/// The association that converged, against who each plot really was: the same seed
/// with every identity gives the same measurements. (associated plots, of another
/// aircraft)
fn misassociated(
    s: &Scenario,
    seed: u64,
    obs: &Observations,
    solution: &NetworkSolution,
) -> (usize, usize) {
    let mut priors = initial_priors(&s.config.network);
    for (p, e) in priors.iter_mut().zip(&solution.estimates) {
        if e.status == Status::Accepted {
            *p = prior_of(e.bias, &e.sigma);
        }
    }
    let (_, report) = associate(obs, &s.config.network, &priors);
    let mut twin = s.clone();
    twin.simulation.identity = Default::default();
    let truth_of: HashMap<(usize, u64, u64), String> = twin
        .run_seeded(seed)
        .plots
        .iter()
        .map(|p| {
            (
                (p.radar.index(), p.time_s.to_bits(), p.range_m.to_bits()),
                p.target.as_deref().unwrap_or("").to_string(),
            )
        })
        .collect();
    let mut members: BTreeMap<u32, Vec<String>> = BTreeMap::new();
    for (r, list) in report.assignment.iter().enumerate() {
        for (i, a) in list.iter().enumerate() {
            if let Some(id) = a {
                let p = &obs.anonymous[r][i].sample;
                let key = (r, p.time_s.to_bits(), p.range_m.to_bits());
                members.entry(*id).or_default().push(truth_of[&key].clone());
            }
        }
    }
    let (mut assigned, mut wrong) = (0, 0);
    for (id, truths) in members {
        let name = obs.names.get(id as usize).map(|t| t.to_string());
        let own = match name.filter(|n| !n.starts_with('~')) {
            Some(address) => address,
            None => {
                let mut counts = BTreeMap::<&str, usize>::new();
                truths
                    .iter()
                    .for_each(|t| *counts.entry(t).or_default() += 1);
                counts
                    .into_iter()
                    .max_by_key(|(_, c)| *c)
                    .map(|(t, _)| t.to_string())
                    .unwrap_or_default()
            }
        };
        assigned += truths.len();
        wrong += truths.iter().filter(|t| **t != own).count();
    }
    (assigned, wrong)
}
