//! The estimator on simulated networks: exact recovery from noise-free data, honest
//! uncertainty, the outlier gate, chains, joint mode, and the wgs84 frame.

mod common;

use gridlock::alignment::associate::associate;
use gridlock::config::{Mode, NoiseWeighting};
use gridlock::domain::params::{Datum, NamedParams, Param, ParamMask, ParamValues};
use gridlock::registration::{HeldCalibration, Status, initial_priors, register, register_network};
use gridlock::simulate::{Scenario, SimOutput, flat_equivalent};
use proptest::prelude::*;

fn set_truth(s: &mut Scenario, id: &str, truth: NamedParams) {
    s.simulation
        .radar
        .iter_mut()
        .find(|r| r.id == id)
        .unwrap()
        .truth = truth;
}

fn all_six() -> ParamMask {
    ParamMask::from_names(&[
        "range_offset".into(),
        "azimuth_offset".into(),
        "site".into(),
        "range_gain".into(),
        "time_offset".into(),
    ])
    .unwrap()
}

/// Every estimated parameter within `k` reported sigmas of the truth.
fn assert_within(out: &SimOutput, s: &Scenario, mode: Mode, k: f64) {
    let solution = register(
        &s.config.network,
        &out.observations(&s.config.network),
        mode,
        None,
    );
    for est in &solution.estimates {
        if est.status == Status::Uncalibrated {
            // A master without reference data: no values, nothing to compare.
            assert!(
                out.references.is_empty() && est.parameters.is_empty(),
                "{est:?}"
            );
            continue;
        }
        assert_eq!(est.status, Status::Accepted, "{est:?}");
        for e in out.truth.compare(est) {
            assert!(
                e.normalized().abs() <= k,
                "{} {}: error {} vs sigma {}",
                est.radar,
                e.param.name(),
                e.error(),
                e.sigma
            );
        }
    }
}

fn magnitude(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    (lo..hi, any::<bool>()).prop_map(|(m, neg)| if neg { -m } else { m })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Noise-free plots with random biases (all six parameters) are recovered to 1e-6.
    #[test]
    fn noise_free_random_biases_are_recovered(
        range in magnitude(50.0, 3000.0),
        azimuth in magnitude(0.02, 1.5),
        east in magnitude(20.0, 800.0),
        north in magnitude(20.0, 800.0),
        gain in magnitude(1e-5, 2e-3),
        time in magnitude(0.05, 3.0),
    ) {
        let mut s = common::scenario("two-radar");
        s.simulation.noise = false;
        s.config.network.radars[1].estimate = all_six();
        let truth = NamedParams {
            range_offset_m: range,
            azimuth_offset_deg: azimuth,
            site_east_m: east,
            site_north_m: north,
            range_gain: gain,
            time_offset_s: time,
        };
        set_truth(&mut s, "B", truth);
        let out = s.run();
        let solution = register(&s.config.network, &out.observations(&s.config.network), Mode::Sequential, None);
        let b = &solution.estimates[1];
        prop_assert_eq!(b.status, Status::Accepted);
        for p in Param::ALL {
            let (t, e) = (truth.get(p), b.params.get(p).unwrap_or(f64::NAN));
            // Epoch seconds near 1.7e9 resolve 2.4e-7 s: the time offset cannot do better.
            let floor = if p == Param::TimeOffset { 1e-6 } else { 0.0 };
            prop_assert!((e - t).abs() <= (1e-6 * t.abs()).max(floor), "{}: {} vs {}", p.name(), e, t);
        }
    }
}

/// Identical input, identical output to the bit: every std `HashMap` built in the run
/// gets a new random seed, and links are solved on several threads; neither may show.
#[test]
fn registration_is_bit_identical_from_run_to_run() {
    for name in ["five-radar", "five-radar-realistic", "wgs84-paris"] {
        let s = common::scenario(name);
        let out = s.run();
        for mode in [Mode::Sequential, Mode::Joint] {
            let run = || {
                let obs = out.observations(&s.config.network);
                let solution = register_network(
                    &s.config.network,
                    &obs,
                    mode,
                    None,
                    &initial_priors(&s.config.network),
                );
                serde_json::to_string(&solution).unwrap()
            };
            let first = run();
            for _ in 0..3 {
                assert_eq!(run(), first, "{name} {mode:?}");
            }
        }
    }
}

#[test]
fn two_radar_estimate_is_within_three_sigma_in_both_modes() {
    let s = common::scenario("two-radar");
    let out = s.run();
    assert_within(&out, &s, Mode::Sequential, 3.0);
    assert_within(&out, &s, Mode::Joint, 3.0);
}

#[test]
fn five_radar_chain_reaches_e_through_a_neighbour() {
    let s = common::scenario("five-radar");
    let out = s.run();
    let solution = register(
        &s.config.network,
        &out.observations(&s.config.network),
        Mode::Sequential,
        None,
    );
    let by_id = |id: &str| solution.estimates.iter().find(|e| e.radar == id).unwrap();
    assert_eq!(by_id("A").reference.as_deref(), Some("reference"));
    let e = by_id("E");
    assert!(
        e.reference.as_deref().is_some_and(|r| r != "A"),
        "{:?}",
        e.reference
    );
    // 40 parameter estimates in the two modes: 4 sigma keeps the false alarm rate small.
    assert_within(&out, &s, Mode::Sequential, 4.0);
    assert_within(&out, &s, Mode::Joint, 4.0);
    // Absolute sigmas grow down the chain: E is no better known than its reference.
    let r = by_id(e.reference.as_deref().unwrap());
    // Every parameter (measured 1.4-1.9 times its reference's).
    let estimated: Vec<Param> = Param::ALL
        .into_iter()
        .filter(|p| e.parameters.contains(&p.name()))
        .collect();
    assert_eq!(estimated.len(), 4);
    for p in estimated {
        let (chained, reference) = (e.sigma.get(p).unwrap(), r.sigma.get(p).unwrap());
        assert!(
            chained > reference,
            "{}: {chained} <= {reference}",
            p.name()
        );
    }
}

#[test]
fn reported_sigmas_are_consistent_over_monte_carlo_runs() {
    let s = common::scenario("five-radar");
    let (mut sum_sq, mut n, mut beyond) = (0.0, 0usize, 0usize);
    for seed in 0..12 {
        let out = s.run_seeded(100 + seed);
        let solution = register(
            &s.config.network,
            &out.observations(&s.config.network),
            Mode::Sequential,
            None,
        );
        for est in &solution.estimates {
            assert_eq!(est.status, Status::Accepted);
            for e in out.truth.compare(est) {
                sum_sq += e.normalized().powi(2);
                n += 1;
                beyond += usize::from(e.normalized().abs() > 3.5);
            }
        }
    }
    let rms = (sum_sq / n as f64).sqrt();
    assert!((0.8..1.25).contains(&rms), "RMS normalised error {rms}");
    assert!(beyond <= 2, "{beyond} of {n} beyond 3.5 sigma");
}

#[test]
fn range_gain_and_time_offset_are_estimated_with_noise() {
    let mut s = common::scenario("two-radar");
    s.config.network.radars[1].estimate = all_six();
    set_truth(
        &mut s,
        "B",
        NamedParams {
            range_offset_m: 500.0,
            azimuth_offset_deg: -0.2,
            site_east_m: 100.0,
            site_north_m: 80.0,
            range_gain: 4e-4,
            time_offset_s: 1.5,
        },
    );
    s.simulation.duration_s = 1800.0;
    assert_within(&s.run(), &s, Mode::Sequential, 3.0);
}

#[test]
fn mis_associations_are_gated_out() {
    let s = common::scenario("two-radar");
    let mut out = s.run();
    // One B plot in 25 carries another target's identity.
    let mut k = 0;
    for p in out
        .plots
        .iter_mut()
        .filter(|p| p.radar == gridlock::domain::RadarIdx(1))
    {
        k += 1;
        if k % 25 == 0 {
            p.target = Some(
                if p.target.as_deref() == Some("r1") {
                    "r2"
                } else {
                    "r1"
                }
                .into(),
            );
        }
    }
    let solution = register(
        &s.config.network,
        &out.observations(&s.config.network),
        Mode::Sequential,
        None,
    );
    let b = &solution.estimates[1];
    assert!(b.rejected_pairs >= 20, "rejected {}", b.rejected_pairs);
    assert_within(&out, &s, Mode::Sequential, 3.0);
}

#[test]
fn one_short_straight_route_is_not_accepted() {
    let mut s = common::scenario("two-radar");
    s.simulation.synchronous_period_s = Some(10.0);
    s.simulation.target.retain(|t| t.id == "r1");
    s.config.network.registration.min_pairs = 5;
    let mut out = s.run();
    let mut seen = [0usize; 2];
    out.plots.retain(|p| {
        seen[p.radar.index()] += 1;
        seen[p.radar.index()] <= 11
    });
    let solution = register(
        &s.config.network,
        &out.observations(&s.config.network),
        Mode::Sequential,
        None,
    );
    assert_eq!(solution.estimates[1].status, Status::IllConditioned);
    s.config.network.registration.min_pairs = 20;
    let solution = register(
        &s.config.network,
        &out.observations(&s.config.network),
        Mode::Sequential,
        None,
    );
    assert_eq!(solution.estimates[1].status, Status::InsufficientData);
}

/// README: "radars 240–300 km apart register within 2.5 σ in the wgs84 frame where the
/// flat plane is off by 150–290 σ" (`evidence frames`, the scenario's own seed).
#[test]
fn wgs84_long_baselines_need_the_wgs84_frame() {
    let s = common::scenario("wgs84-paris");
    let out = s.run();
    assert_within(&out, &s, Mode::Sequential, 2.5);
    let (flat, flat_out) = flat_equivalent(&s.config.network, &out);
    let solution = register(&flat, &flat_out.observations(&flat), Mode::Sequential, None);
    let worst = solution
        .estimates
        .iter()
        .flat_map(|e| flat_out.truth.compare(e))
        .map(|e| e.normalized().abs())
        .fold(0.0, f64::max);
    assert!(worst > 100.0, "flat frame worst error only {worst} sigma");
}

/// Real trajectories turn, so linear time alignment leaves a small model error even
/// without noise; it stays well inside the reported uncertainty.
#[test]
fn wgs84_noise_free_error_is_small_against_sigma() {
    let mut s = common::scenario("wgs84-paris");
    s.simulation.noise = false;
    let out = s.run();
    let solution = register(
        &s.config.network,
        &out.observations(&s.config.network),
        Mode::Sequential,
        None,
    );
    for est in &solution.estimates {
        for e in out.truth.compare(est) {
            assert!(
                e.normalized().abs() < 0.5,
                "{} {}: {}",
                est.radar,
                e.param.name(),
                e.error()
            );
        }
    }
}

/// The five-radar network with its master's GPS/ADS-B references removed.
fn without_references(s: &Scenario, seed: u64) -> SimOutput {
    let mut out = s.run_seeded(seed);
    out.references.clear();
    out
}

/// A master never calibrated on references is not a measured zero, and the network is
/// labelled relative to it; once in either mode.
#[test]
fn a_master_without_references_is_uncalibrated_and_the_network_relative_to_it() {
    let s = common::scenario("five-radar");
    let out = without_references(&s, 7);
    for mode in [Mode::Sequential, Mode::Joint] {
        let solution = register(
            &s.config.network,
            &out.observations(&s.config.network),
            mode,
            None,
        );
        for est in &solution.estimates {
            assert!(est.status != Status::Accepted || est.pairs > 0, "{est:?}");
            if est.radar == "A" {
                assert_eq!(est.status, Status::Uncalibrated);
                assert_eq!(est.params, ParamValues::default(), "no values: {est:?}");
                assert_eq!(est.sigma, ParamValues::default());
                assert_eq!(est.datum, None);
            } else {
                assert_eq!(est.status, Status::Accepted, "{est:?}");
                assert_eq!(est.datum, Some(Datum::Relative), "{mode:?} {}", est.radar);
                assert_eq!(est.relative_to.as_deref(), Some("A"));
            }
        }
        // Relative sigmas cannot cover the master's own bias: passed off as absolute they
        // would be confidently wrong, which is why they are labelled.
        let worst = solution
            .estimates
            .iter()
            .flat_map(|e| out.truth.compare(e))
            .map(|e| e.normalized().abs())
            .fold(0.0, f64::max);
        assert!(worst > 10.0, "{mode:?}: worst {worst}σ against the truth");
    }
}

/// When the references drop out, the master's last calibration is held and the slaves
/// are registered against the corrected master: absolute, within their sigmas.
#[test]
fn a_held_master_calibration_keeps_the_network_absolute() {
    let s = common::scenario("five-radar");
    let calibrated = register(
        &s.config.network,
        &s.run_seeded(11).observations(&s.config.network),
        Mode::Sequential,
        None,
    );
    let a = &calibrated.estimates[0];
    assert_eq!(
        (a.status, a.datum),
        (Status::Accepted, Some(Datum::Absolute))
    );
    let held = HeldCalibration {
        run_id: 1,
        parameters: s.config.network.radars[0].estimate.params().collect(),
        bias: a.bias,
        covariance: a.bias_covariance,
    };
    let out = without_references(&s, 12);
    for mode in [Mode::Sequential, Mode::Joint] {
        let solution = register(
            &s.config.network,
            &out.observations(&s.config.network),
            mode,
            Some(&held),
        );
        let master = &solution.estimates[0];
        assert_eq!(master.status, Status::Held);
        assert_eq!(master.held_from_run, Some(1));
        assert_eq!(master.params, a.params);
        for est in &solution.estimates[1..] {
            assert_eq!(est.status, Status::Accepted, "{est:?}");
            assert_eq!(est.datum, Some(Datum::Absolute));
            for e in out.truth.compare(est) {
                assert!(
                    e.normalized().abs() <= 4.0,
                    "{mode:?} {} {}: error {} vs sigma {}",
                    est.radar,
                    e.param.name(),
                    e.error(),
                    e.sigma
                );
            }
        }
    }
}

/// The scenario with every radar's configured noise `factor` times its true noise.
fn with_configured_noise(mut s: Scenario, factor: f64) -> Scenario {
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
    }
    s
}

/// Weighting every radar by its estimated noise.
fn weighted_by_estimated_noise(mut s: Scenario) -> Scenario {
    for rc in &mut s.config.network.radars {
        rc.noise = NoiseWeighting::Estimated;
    }
    s
}

#[test]
fn noise_is_estimated_within_ten_percent_whatever_was_configured() {
    for factor in [0.5, 1.0, 2.0] {
        let mut s = with_configured_noise(common::scenario("five-radar"), factor);
        if factor != 1.0 {
            s = weighted_by_estimated_noise(s);
        }
        // The scenario as shipped (its own seed).
        let out = s.run();
        let solution = register(
            &s.config.network,
            &out.observations(&s.config.network),
            Mode::Sequential,
            None,
        );
        for (est, sr) in solution.estimates.iter().zip(&s.simulation.radar) {
            let noise = est.noise.expect("every radar has pairs");
            let sigma = est.noise_sigma.unwrap();
            let range = sr.range_sigma_m.unwrap();
            let azimuth = sr.azimuth_sigma_deg.unwrap();
            println!(
                "x{factor} {}: range {:.2} ± {:.2} (truth {range}), azimuth {:.4} ± {:.4} (truth {azimuth})",
                est.radar,
                noise.range_sigma_m,
                sigma.range_sigma_m,
                noise.azimuth_sigma_deg,
                sigma.azimuth_sigma_deg
            );
            assert!((noise.range_sigma_m / range - 1.0).abs() < 0.1, "{est:?}");
            assert!(
                (noise.azimuth_sigma_deg / azimuth - 1.0).abs() < 0.1,
                "{est:?}"
            );
            // The standard errors are honest: the truth within 4 of them.
            assert!(
                (noise.range_sigma_m - range).abs() < 4.0 * sigma.range_sigma_m,
                "{est:?}"
            );
            assert!(
                (noise.azimuth_sigma_deg - azimuth).abs() < 4.0 * sigma.azimuth_sigma_deg,
                "{est:?}"
            );
        }
    }
}

#[test]
fn estimated_noise_keeps_sigmas_honest_when_the_configured_noise_is_twice_off() {
    for factor in [0.5, 2.0] {
        let s = weighted_by_estimated_noise(with_configured_noise(
            common::scenario("five-radar"),
            factor,
        ));
        let (mut sum_sq, mut n, mut beyond) = (0.0, 0usize, 0usize);
        for seed in 0..15 {
            let out = s.run_seeded(300 + seed);
            let solution = register(
                &s.config.network,
                &out.observations(&s.config.network),
                Mode::Sequential,
                None,
            );
            for est in &solution.estimates {
                assert_eq!(est.status, Status::Accepted, "x{factor}: {est:?}");
                for e in out.truth.compare(est) {
                    sum_sq += e.normalized().powi(2);
                    n += 1;
                    beyond += usize::from(e.normalized().abs() > 3.5);
                }
            }
        }
        let rms = (sum_sq / n as f64).sqrt();
        println!("x{factor}: RMS z {rms:.3} over {n}, {beyond} beyond 3.5 sigma");
        assert!(
            (0.8..1.25).contains(&rms),
            "x{factor}: RMS normalised error {rms}"
        );
        assert!(beyond <= 2, "x{factor}: {beyond} of {n} beyond 3.5 sigma");
    }
}

/// The five-radar scenario with half the aircraft without Mode S, two aircraft on each
/// Mode 3/A code and a share of primary-only plots.
fn without_identities(primary_only: f64) -> Scenario {
    let mut s = common::scenario("five-radar");
    s.simulation.identity.without_mode_s = 0.5;
    s.simulation.identity.aircraft_per_code = 2;
    s.simulation.identity.primary_only = primary_only;
    s
}

#[test]
fn plots_without_an_address_are_associated_and_the_estimates_stay_honest() {
    for (primary, track_numbers) in [(0.0, true), (0.1, true), (0.1, false)] {
        let mut s = without_identities(primary);
        // Without station track numbers, plots are chained into tracklets.
        s.simulation.identity.track_numbers = track_numbers;
        let out = s.run_seeded(11);
        let anonymous = out.plots.iter().filter(|p| p.target.is_none()).count();
        assert!(
            anonymous > out.plots.len() / 3,
            "{anonymous} of {}",
            out.plots.len()
        );
        let obs = out.observations(&s.config.network);
        let solution = register_network(
            &s.config.network,
            &obs,
            Mode::Sequential,
            None,
            &initial_priors(&s.config.network),
        );
        for est in &solution.estimates {
            let a = est.association.expect("pairs");
            println!(
                "primary {primary}, tracks {track_numbers}: {} {:?} {:?}",
                est.radar, est.status, a
            );
            assert_eq!(est.status, Status::Accepted, "{est:?}");
            for e in out.truth.compare(est) {
                assert!(e.normalized().abs() < 4.0, "{} {:?}", est.radar, e);
            }
        }
        let gated: usize = solution
            .estimates
            .iter()
            .filter_map(|e| e.association)
            .map(|a| a.gated_pairs)
            .sum();
        assert!(gated > 1000, "{gated} pairs by association");
    }
}

/// A primary plot of a Mode S aircraft without a station track number joins the track
/// it continues, and never another aircraft's.
#[test]
fn primary_plots_continue_their_identified_track() {
    let mut s = common::scenario("five-radar");
    s.simulation.identity.primary_only = 0.1;
    s.simulation.identity.track_numbers = false;
    let out = s.run_seeded(11);
    let obs = out.observations(&s.config.network);
    let (_, report) = associate(&obs, &s.config.network, &initial_priors(&s.config.network));
    // The same seed with every identity makes the same measurements.
    let mut twin = s.clone();
    twin.simulation.identity = Default::default();
    let truth: std::collections::HashMap<(usize, u64, u64), String> = twin
        .run_seeded(11)
        .plots
        .iter()
        .map(|p| {
            let key = (p.radar.index(), p.time_s.to_bits(), p.range_m.to_bits());
            (key, p.target.as_deref().unwrap_or_default().to_string())
        })
        .collect();
    let (mut total, mut joined) = (0, 0);
    for (r, plots) in obs.anonymous.iter().enumerate() {
        for (i, plot) in plots.iter().enumerate() {
            total += 1;
            let Some(id) = report.assignment[r][i] else {
                continue;
            };
            joined += 1;
            let key = (
                r,
                plot.sample.time_s.to_bits(),
                plot.sample.range_m.to_bits(),
            );
            assert_eq!(*obs.names[id as usize], *truth[&key], "radar {r} plot {i}");
        }
    }
    println!("{joined} of {total} primary plots joined their track");
    assert!(total > 500, "{total} primary plots");
    assert!(joined * 100 >= total * 95, "{joined} of {total} joined");
}

/// At the estimates, each link's whitened residuals are standard normal where the noise
/// model holds (simulated data): what the report draws against the curve.
#[test]
fn whitened_residuals_are_standard_normal_on_simulated_data() {
    let s = common::scenario("five-radar");
    let out = s.run();
    let obs = out.observations(&s.config.network);
    let mut solution = register_network(
        &s.config.network,
        &obs,
        s.config.network.mode,
        None,
        &initial_priors(&s.config.network),
    );
    gridlock::registration::attach_residuals(&s.config.network, &obs, &mut solution);
    assert_eq!(solution.estimates.len(), 5);
    for (radar, e) in s.config.network.radars.iter().zip(&solution.estimates) {
        let r = e.residuals.as_ref().expect("every radar's own link");
        assert!(r.pairs > 500, "{}: {} pairs", radar.id, r.pairs);
        // Standard errors here are about 0.02 (mean) and 0.015 (sd).
        assert!(r.mean.abs() < 0.1, "{}: mean {}", radar.id, r.mean);
        assert!((0.9..1.1).contains(&r.sd), "{}: sd {}", radar.id, r.sd);
        // The histogram holds every component inside ±4 (a normal draw is beyond with p = 6e-5).
        let binned: usize = r.histogram.iter().sum();
        assert_eq!(binned + r.outside, 2 * r.pairs);
        assert!(
            r.outside * 1000 < r.pairs,
            "{}: {} outside",
            radar.id,
            r.outside
        );
    }
}

/// A value with a zero or missing sigma claims certainty: every truth check fails it.
#[test]
fn a_value_without_a_sigma_fails_every_truth_check() {
    use gridlock::simulate::ParamError;
    let at = |sigma: f64| ParamError {
        param: Param::RangeOffset,
        truth: 10.0,
        estimate: 10.0,
        sigma,
    };
    assert_eq!(at(2.0).normalized(), 0.0);
    for sigma in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert_eq!(at(sigma).normalized(), f64::INFINITY, "sigma {sigma}");
    }
    // Compared against the truth, an estimate with a value and no sigma is kept (never
    // skipped) with sigma 0.
    let s = common::scenario("two-radar");
    let out = s.run();
    let mut est = register(
        &s.config.network,
        &out.observations(&s.config.network),
        Mode::Sequential,
        None,
    )
    .estimates
    .remove(1);
    est.sigma.range_offset_m = None;
    let errors = out.truth.compare(&est);
    let range = errors
        .iter()
        .find(|e| e.param == Param::RangeOffset)
        .unwrap();
    assert_eq!(range.normalized(), f64::INFINITY);
}

/// `config/scenarios/psr.toml`: primaries with biases of their own, registered apart.
fn psr_scenario() -> Scenario {
    Scenario::load(std::path::Path::new("config/scenarios/psr.toml")).unwrap()
}

#[test]
fn primary_channels_apart_are_each_within_four_and_a_half_sigma_in_both_modes() {
    let s = psr_scenario();
    let out = s.run_seeded(7100);
    let network = &s.config.network;
    for mode in [Mode::Sequential, Mode::Joint] {
        let solution = register_network(
            network,
            &out.observations(network),
            mode,
            None,
            &initial_priors(network),
        );
        let ids: Vec<&str> = solution
            .estimates
            .iter()
            .map(|e| e.radar.as_str())
            .collect();
        assert_eq!(ids, ["A", "B", "C", "D", "E", "B/psr", "C/psr", "D/psr"]);
        for est in &solution.estimates {
            assert_eq!(est.status, Status::Accepted, "{mode:?} {est:?}");
            let errors = out.truth.compare(est);
            assert!(errors.len() >= 2, "{} has values", est.radar);
            for e in errors {
                assert!(
                    e.normalized().abs() <= 4.5,
                    "{mode:?} {} {}: error {} vs sigma {}",
                    est.radar,
                    e.param.name(),
                    e.error(),
                    e.sigma
                );
            }
        }
        // A channel shares its radar's site: it reports none, and corrects with its radar's.
        let b = &solution.estimates[1];
        let b_psr = &solution.estimates[5];
        assert_eq!(b_psr.reference.as_deref(), Some("B"));
        assert_eq!(b_psr.params.site_east_m, None);
        assert_eq!(
            b_psr.bias[Param::SiteEast.slot()],
            b.bias[Param::SiteEast.slot()]
        );
    }
}

#[test]
fn the_same_plots_as_one_sensor_do_not_fit_where_the_primaries_differ() {
    let s = psr_scenario();
    let mut out = s.run_seeded(7100);
    let network = &s.config.network;
    let apart = register(network, &out.observations(network), Mode::Sequential, None);
    let one = network.without_channels();
    for p in &mut out.plots {
        p.radar = network.pedestal(p.radar);
    }
    let together = register(&one, &out.observations(&one), Mode::Sequential, None);
    let chi2 = |solution: &gridlock::registration::NetworkSolution, id: &str| {
        let e = solution.estimates.iter().find(|e| e.radar == id).unwrap();
        e.chi2_per_dof.unwrap()
    };
    // The primary's difference is in the one sensor's residuals; apart, both fit.
    for id in ["B", "C", "D"] {
        let (one, split) = (chi2(&together, id), chi2(&apart, id));
        assert!(
            one > 1.5 && split < 1.3,
            "{id}: one sensor {one}, apart {split}"
        );
        let channel = chi2(&apart, &format!("{id}/psr"));
        assert!(channel < 1.3, "{id}/psr: {channel}");
    }
}

#[test]
fn a_configured_channel_without_psr_plots_changes_nothing_and_has_insufficient_data() {
    let mut with = psr_scenario();
    for r in &mut with.simulation.radar {
        r.psr = None;
    }
    let out = with.run_seeded(5);
    let network = &with.config.network;
    let without = network.without_channels();
    let apart = register(network, &out.observations(network), Mode::Sequential, None);
    let one = register(
        &without,
        &out.observations(&without),
        Mode::Sequential,
        None,
    );
    assert_eq!(apart.estimates[..5], one.estimates[..]);
    for e in &apart.estimates[5..] {
        assert_eq!(e.status, Status::InsufficientData, "{e:?}");
        assert!(e.parameters.is_empty(), "{e:?}");
    }
    // And it is said: its plots are corrected with the radar's set.
    let said: Vec<&String> = apart
        .warnings
        .iter()
        .filter(|w| w.contains("/psr"))
        .collect();
    assert_eq!(said.len(), 3, "{:?}", apart.warnings);
    assert!(
        said[0].starts_with("B/psr: 0 PSR-only pairs") && said[0].ends_with("corrected with B's"),
        "{}",
        said[0]
    );
}
