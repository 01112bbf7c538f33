//! The statistical claims of README.md and docs/ESTIMATOR.md, asserted over Monte Carlo
//! runs with the seeds of the examples that measured them: each band of z narrow
//! enough to fail on a covariance 1.5 times too large or too small (checked in the test
//! itself: the same z values with their sigmas scaled by √1.5 either way must fail it),
//! and the integrity tables' counts as they are documented.
//!
//! Slow (a few minutes in release): `#[ignore]`d so that `cargo test --release` stays
//! quick; `.ci/run` runs them with
//! `cargo test --release --test claims -- --ignored`.

use std::collections::BTreeMap;

use gridlock::config::{Mode, Weighting};
use gridlock::domain::params::Datum;
use gridlock::domain::params::{BiasVector, Param};
use gridlock::registration::lsrm::{Link, Problem, Source};
use gridlock::registration::{Status, initial_priors, register, register_network};
use gridlock::simulate::{ParamError, Scenario};

// The examples' measures of an estimate against the truth, shared rather than copied.
#[path = "../examples/support/mod.rs"]
mod support;
use support::scenario;

/// Mean z² of a group is honest within [1/√1.5, √1.5]: the geometric midpoints between
/// an honest covariance (1) and one 1.5 times off (1.5 or 1/1.5).
const BAND: (f64, f64) = (0.816_496_580_927_726, 1.224_744_871_391_589);

/// Pooled z² of named groups.
#[derive(Default)]
struct Groups(BTreeMap<String, (f64, usize)>);

impl Groups {
    fn add(&mut self, group: String, z: f64) {
        let g = self.0.entry(group).or_default();
        g.0 += z * z;
        g.1 += 1;
    }

    /// Every group's mean z² in the band, and out of it with the sigmas 1.5 times off
    /// in covariance either way (the band can tell an honest covariance from those).
    fn assert_honest(&self, what: &str, at_least: usize) {
        assert!(!self.0.is_empty(), "{what}: no groups");
        for (name, (sum, n)) in &self.0 {
            let mean = sum / *n as f64;
            eprintln!(
                "{what} {name}: mean z² {mean:.3} over {n} (RMS z {:.3})",
                mean.sqrt()
            );
            assert!(*n >= at_least, "{what} {name}: {n} values");
            let inside = |m: f64| (BAND.0..=BAND.1).contains(&m);
            assert!(
                inside(mean),
                "{what} {name}: mean z² {mean:.3} outside {BAND:?}"
            );
            assert!(
                !inside(mean / 1.5) && !inside(mean * 1.5),
                "{what} {name}: the band cannot tell a 1.5x covariance error ({mean:.3})"
            );
        }
    }
}

fn class(e: &ParamError) -> String {
    e.param.name().to_string()
}

/// README: "RMS normalised error 0.93–1.08 for every parameter, 0.03 % beyond 3.5 σ"
/// (docs/ESTIMATOR.md "Consistency on the five-radar network"): per parameter of every
/// radar (300 values), per parameter class over the five radars and per radar over its
/// parameters (the chained radar E
/// on its own, so a covariance wrong only down the chain fails too), in both modes.
#[test]
#[ignore = "slow Monte Carlo: cargo test --release --test claims -- --ignored"]
fn five_radar_sigmas_are_honest_per_parameter_and_per_radar() {
    // The seeds of `evidence consistency --runs 300`: the figures are the documented ones.
    const RUNS: u64 = 300;
    let s = scenario("five-radar");
    for mode in [Mode::Sequential, Mode::Joint] {
        let (mut by_class, mut by_radar) = (Groups::default(), Groups::default());
        let mut by_param = Groups::default();
        let (mut total, mut beyond) = (0usize, 0usize);
        for run in 0..RUNS {
            let out = s.run_seeded(5000 + run);
            let solution = register(
                &s.config.network,
                &out.observations(&s.config.network),
                mode,
                None,
            );
            for est in &solution.estimates {
                assert_eq!(est.status, Status::Accepted, "{mode:?} run {run}: {est:?}");
                let errors = out.truth.compare(est);
                assert_eq!(errors.len(), 4, "{}: {errors:?}", est.radar);
                for e in errors {
                    let z = e.normalized();
                    by_class.add(class(&e), z);
                    by_radar.add(est.radar.clone(), z);
                    by_param.add(format!("{} {}", est.radar, class(&e)), z);
                    total += 1;
                    beyond += usize::from(z.abs() > 3.5);
                }
            }
        }
        by_class.assert_honest(&format!("{mode:?}"), 5 * RUNS as usize);
        by_radar.assert_honest(&format!("{mode:?}"), 4 * RUNS as usize);
        by_param.assert_honest(&format!("{mode:?}"), RUNS as usize);
        // A normal z is beyond 3.5 in 0.047 % of draws: about 2.8 of 6 000.
        eprintln!("{mode:?}: {beyond} of {total} beyond 3.5 sigma");
        assert!(
            beyond <= 10,
            "{mode:?}: {beyond} of {total} beyond 3.5 sigma"
        );
    }
}

/// README: "the estimator reaches the Cramér–Rao bound" (docs/ESTIMATOR.md "Efficiency
/// against the Cramér-Rao bound", the seed's two radars sampled at common instants):
/// the RMSE of each parameter of B within 7 % of the bound over the documented 1000
/// runs (their seeds: standard error of the ratio 2.2 %), the reported sigma within 5 %
/// of it (a covariance 1.5 times off moves it by 22 %), and the seed's unweighted sum of
/// squares farther from it.
#[test]
#[ignore = "slow Monte Carlo: cargo test --release --test claims -- --ignored"]
fn two_radar_estimates_reach_the_cramer_rao_bound() {
    const RUNS: u64 = 1000;
    let mut s = scenario("two-radar");
    s.simulation.synchronous_period_s = Some(4.0);
    let b = s.config.network.radar_index("B").unwrap();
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
        params[b] = out.truth.radars["B"].to_internal();
        problem
            .information(&params)
            .try_inverse()
            .expect("invertible")
    };
    let mut unweighted = s.config.clone();
    unweighted.network.registration.weighting = Weighting::Unweighted;
    let params: Vec<Param> = s.config.network.radars[b].estimate.params().collect();
    let (mut sq, mut sq_unweighted, mut sigma) = (
        vec![0.0; params.len()],
        vec![0.0; params.len()],
        vec![0.0; params.len()],
    );
    for run in 0..RUNS {
        let out = s.run_seeded(1000 + run);
        let obs = out.observations(&s.config.network);
        let est = &register(&s.config.network, &obs, Mode::Sequential, None).estimates[b];
        assert_eq!(est.status, Status::Accepted, "run {run}");
        for (i, e) in out.truth.compare(est).iter().enumerate() {
            assert_eq!(e.param, params[i]);
            sq[i] += e.error().powi(2);
            sigma[i] += e.sigma;
        }
        let plain = &register(&unweighted.network, &obs, Mode::Sequential, None).estimates[b];
        for (i, e) in out.truth.compare(plain).iter().enumerate() {
            sq_unweighted[i] += e.error().powi(2);
        }
    }
    let n = RUNS as f64;
    let mut worse = 0.0;
    for (i, p) in params.iter().enumerate() {
        let bound = crb[(i, i)].sqrt() * p.to_edge();
        let rmse = (sq[i] / n).sqrt() / bound;
        let reported = sigma[i] / n / bound;
        let plain = (sq_unweighted[i] / n).sqrt() / bound;
        eprintln!(
            "{}: RMSE/CRB {rmse:.3}, reported σ/CRB {reported:.3}, unweighted {plain:.3}",
            p.name()
        );
        assert!(
            (0.93..=1.07).contains(&rmse),
            "{}: RMSE/CRB {rmse}",
            p.name()
        );
        assert!(
            (0.95..=1.05).contains(&reported),
            "{}: reported σ/CRB {reported}",
            p.name()
        );
        worse += plain / params.len() as f64;
    }
    // The plain LSRM is 12-53 % worse per parameter (1000 runs); here on average.
    assert!(worse > 1.1, "unweighted RMSE/CRB {worse} on average");
}

/// The continental grid of 25 radars (`continental-25.toml`, seed 1000 + run as
/// `evidence continental` runs it), 40 networks in each mode.
fn continental(run: u64, anchors: &str) -> Scenario {
    let path = "config/scenarios/continental-25.toml";
    let mut t: toml::Table = std::fs::read_to_string(path).unwrap().parse().unwrap();
    let sim = t["simulation"].as_table_mut().unwrap();
    sim.insert("seed".into(), (1000 + run as i64).into());
    t["registration"]
        .as_table_mut()
        .unwrap()
        .insert("anchors".into(), anchors.into());
    Scenario::parse(&toml::to_string(&t).unwrap(), path, None).unwrap()
}

/// RMS site error (m) by ring (the grid distance from the master G0) over `runs`
/// networks, and the z of every accepted absolute estimate by class and by ring;
/// `acted` counts the runs whose integrity tests took anything out.
fn continental_figures(
    runs: u64,
    anchors: &str,
    mode: Mode,
    acted: &mut usize,
) -> (BTreeMap<usize, f64>, Groups, Groups) {
    let (mut by_class, mut by_ring) = (Groups::default(), Groups::default());
    let mut site: BTreeMap<usize, (f64, usize)> = BTreeMap::new();
    for run in 0..runs {
        let s = continental(run, anchors);
        let cols = 5;
        let out = s.run();
        let obs = out.observations(&s.config.network);
        let solution = register_network(
            &s.config.network,
            &obs,
            mode,
            None,
            &initial_priors(&s.config.network),
        );
        // An integrity test's false alarm marks an estimate or drops references (never
        // a wrong value): counted by run, and bounded below.
        let i = &solution.integrity;
        let mut taken = !i.excluded.is_empty() || i.latency_removed_s != 0.0 || i.withdrawn;
        for (i, e) in solution.estimates.iter().enumerate() {
            if e.status != Status::Accepted {
                eprintln!("{mode:?} run {run}: {} {:?}", e.radar, e.status);
                taken = true;
                continue;
            }
            assert_eq!(e.datum, Some(Datum::Absolute), "{}", e.radar);
            let ring = (i / cols).max(i % cols);
            let errors = out.truth.compare(e);
            assert_eq!(errors.len(), 4, "{}: {errors:?}", e.radar);
            for x in &errors {
                by_class.add(class(x), x.normalized());
                // The master's ring alone holds one radar: counted with the first.
                by_ring.add(format!("ring {}", ring.max(1)), x.normalized());
            }
            let of = |p: Param| errors.iter().find(|x| x.param == p).unwrap().error();
            let g = site.entry(ring).or_default();
            g.0 += of(Param::SiteEast).powi(2) + of(Param::SiteNorth).powi(2);
            g.1 += 1;
        }
        *acted += usize::from(taken);
    }
    let site = site
        .into_iter()
        .map(|(ring, (sum, n))| (ring, (sum / n as f64).sqrt()))
        .collect();
    (site, by_class, by_ring)
}

/// README: "continental grids ... keep RMS error/σ at 0.98–1.06 in both modes with every
/// radar anchored where it sees ADS-B ... no growth with the distance from the master"
/// (docs/ESTIMATOR.md "Continental networks"): on 25 radars, mean z² per parameter class
/// and per ring in the band, and the outer ring's site error within 1.5 times the
/// first ring's; at most 1 % of the fault-free runs take anything out by an integrity
/// test's false alarm. The negative control: the seed's chains from the master alone grow it
/// past that on the same networks.
#[test]
#[ignore = "slow Monte Carlo: cargo test --release --test claims -- --ignored"]
fn continental_sigmas_are_honest_and_site_errors_do_not_grow_with_distance() {
    const RUNS: u64 = 40;
    for mode in [Mode::Sequential, Mode::Joint] {
        let mut acted = 0;
        let (site, by_class, by_ring) = continental_figures(RUNS, "every", mode, &mut acted);
        // Fault-free: at most 1 % of the runs take anything out (none of these 40).
        assert!(
            acted * 100 <= RUNS as usize,
            "{mode:?}: {acted} of {RUNS} fault-free runs took something out"
        );
        by_class.assert_honest(&format!("continental {mode:?}"), 24 * RUNS as usize);
        by_ring.assert_honest(&format!("continental {mode:?}"), 15 * RUNS as usize);
        eprintln!("continental {mode:?}: site RMS error by ring {site:?}");
        let (first, outer) = (site[&1], *site.values().last().unwrap());
        assert!(outer <= 1.5 * first, "{mode:?}: {site:?}");
    }
    let (chained, _, _) = continental_figures(10, "master", Mode::Sequential, &mut 0);
    eprintln!("continental, anchors = master: site RMS error by ring {chained:?}");
    assert!(
        *chained.values().last().unwrap() > 1.5 * chained[&1],
        "the ring test cannot tell a chain's growth: {chained:?}"
    );
}

/// The mode and anchoring combinations the integrity tables are measured in.
const INTEGRITY_SETTINGS: [(Mode, gridlock::config::Anchors); 4] = {
    use gridlock::config::Anchors;
    [
        (Mode::Sequential, Anchors::Master),
        (Mode::Joint, Anchors::Master),
        (Mode::Sequential, Anchors::Every),
        (Mode::Joint, Anchors::Every),
    ]
};

/// docs/ESTIMATOR.md "A bound on what is left": a fault-free anchor's separation tests
/// read its links with its anchored neighbours where its solve held them (their
/// reference-only estimates). The 100-radar network of `evidence continental --rows 10
/// --cols 10` run 5 (seed 1005) has G98 anchored on G88 and G99, both about 2σ off in
/// the same direction at their final estimates, which lean on each other (and on G89):
/// read there, its union of links came to χ² 44 against a limit of 28 and took G98 out.
/// Nothing is taken out now, and G98's tests are well inside their limit.
#[test]
#[ignore = "slow Monte Carlo: cargo test --release --test claims -- --ignored"]
fn an_anchor_is_tested_on_its_neighbours_as_it_was_solved_with() {
    let path = "config/scenarios/continental-25.toml";
    let mut t: toml::Table = std::fs::read_to_string(path).unwrap().parse().unwrap();
    let sim = t["simulation"].as_table_mut().unwrap();
    sim.insert("seed".into(), 1005.into());
    let grid = sim["grid"].as_table_mut().unwrap();
    grid.insert("rows".into(), 10.into());
    grid.insert("cols".into(), 10.into());
    let s = Scenario::parse(&toml::to_string(&t).unwrap(), path, None).unwrap();
    let out = s.run();
    let obs = out.observations(&s.config.network);
    let solution = register_network(
        &s.config.network,
        &obs,
        Mode::Sequential,
        None,
        &initial_priors(&s.config.network),
    );
    let taken: Vec<_> = solution
        .estimates
        .iter()
        .filter(|e| e.status != Status::Accepted)
        .map(|e| (&e.radar, e.status, e.integrity.clone()))
        .collect();
    assert!(taken.is_empty(), "{taken:?}");
    let g98 = solution
        .estimates
        .iter()
        .find(|e| e.radar == "G98")
        .unwrap();
    assert_eq!(g98.anchor_neighbours, ["G99", "G88"]);
    let p = g98.integrity.as_ref().unwrap().protection.as_ref().unwrap();
    let (chi2, limit) = (p.separation_chi2.unwrap(), p.separation_limit.unwrap());
    assert!(
        chi2 < 0.5 * limit,
        "G98: separation χ² {chi2} against {limit}"
    );
}

/// One integrity run as the examples make it: seed 9000 + run, with the screening.
fn integrity_run(
    s: &Scenario,
    mode: Mode,
    run: u64,
) -> (
    gridlock::simulate::SimOutput,
    gridlock::registration::NetworkSolution,
) {
    let out = s.run_seeded(9000 + run);
    let obs = out.observations(&s.config.network);
    let solution = register_network(
        &s.config.network,
        &obs,
        mode,
        None,
        &initial_priors(&s.config.network),
    );
    (out, solution)
}

/// docs/ESTIMATOR.md "Integrity of the radars" (`radar_integrity --runs 20`, its seeds
/// 9000 + run), in both modes and with anchors on the master alone and on every radar:
/// fault-free, no radar taken out; a clock drifting 0.5-5 s/h, a radar taken out in
/// every run; a station lying 50-500 m about the aircraft without references (on all of
/// them, half or a quarter), that station taken out as a liar (`disputed`,
/// `separation` or `protection_alarm`) in every run; and in every run of every case no
/// accepted absolute parameter beyond 4.5 sigma, no corrected plot's error beyond its
/// protection level.
#[test]
#[ignore = "slow Monte Carlo: cargo test --release --test claims -- --ignored"]
fn radar_faults_are_taken_out_and_nothing_accepted_is_wrong() {
    use gridlock::registration::integrity::RadarExclusion;
    const RUNS: u64 = 20;
    let lies = [
        RadarExclusion::Disputed,
        RadarExclusion::Separation,
        RadarExclusion::ProtectionAlarm,
    ];
    // (drift of C s/h, lie of B m, the share of B's unreferenced aircraft it is on)
    let cases = [
        (0.0, 0.0, 1.0),
        (0.5, 0.0, 1.0),
        (1.0, 0.0, 1.0),
        (5.0, 0.0, 1.0),
        (0.0, 50.0, 1.0),
        (0.0, 100.0, 1.0),
        (0.0, 500.0, 1.0),
        (0.0, 100.0, 0.5),
        (0.0, 300.0, 0.25),
    ];
    for (mode, anchors) in INTEGRITY_SETTINGS {
        let mut base = scenario("five-radar");
        base.config.network.registration.anchors = anchors;
        for (drift, lie, share) in cases {
            let mut s = base.clone();
            s.simulation.radar[2].clock_drift_s_per_h = drift;
            s.simulation.radar[1].lie_range_m = lie;
            s.simulation.radar[1].lie_share = share;
            let what = format!("{mode:?} {anchors:?} drift {drift} lie {lie} on {share}");
            let mut protection = support::Protection::default();
            let (mut acted, mut named, mut wrong) = (0, 0, 0);
            for run in 0..RUNS {
                let (out, solution) = integrity_run(&s, mode, run);
                let taken: Vec<(&str, RadarExclusion)> = solution
                    .estimates
                    .iter()
                    .filter_map(|e| Some((e.radar.as_str(), e.integrity.as_ref()?.excluded?)))
                    .collect();
                acted += usize::from(!taken.is_empty());
                named += usize::from(lies.iter().any(|x| taken.contains(&("B", *x))));
                wrong += support::beyond(&out, &solution).0;
                protection.add(&out, &solution);
            }
            eprintln!(
                "{what}: acted {acted}, B named {named}, beyond 4.5 sigma {wrong}, beyond PL {}/{}",
                protection.exceeded, protection.protected
            );
            assert_eq!(wrong, 0, "{what}: accepted beyond 4.5 sigma");
            assert_eq!(
                protection.exceeded, 0,
                "{what}: beyond the protection level"
            );
            assert!(protection.protected > 0, "{what}: nothing protected");
            match (drift > 0.0, lie > 0.0) {
                (false, false) => assert_eq!(acted, 0, "{what}: a fault-free exclusion"),
                (true, _) => assert_eq!(acted, RUNS as usize, "{what}: a drift left in"),
                (_, true) => assert_eq!(named, RUNS as usize, "{what}: a liar not named"),
            }
        }
    }
}

/// docs/ESTIMATOR.md "Integrity of the references" (`integrity --runs 20`, seeds
/// 9000 + run, twelve ADS-B aircraft): a reference feed 0.5-20 s late, 1-10 % of the
/// aircraft 100 m-2 km off, in both modes with anchors on the master alone and on every
/// radar: in every run no accepted absolute parameter beyond 4.5 sigma and no error
/// beyond the protection level; fault-free, the screening does nothing.
#[test]
#[ignore = "slow Monte Carlo: cargo test --release --test claims -- --ignored"]
fn reference_faults_leave_nothing_accepted_wrong() {
    const RUNS: u64 = 20;
    // (latency s, share of faulty aircraft, their offset m)
    let cases = [
        (0.0, 0.0, 0.0),
        (0.5, 0.0, 0.0),
        (2.0, 0.0, 0.0),
        (20.0, 0.0, 0.0),
        (0.0, 0.1, 100.0),
        (0.0, 0.1, 800.0),
        (0.0, 0.05, 2000.0),
        (0.0, 0.01, 800.0),
    ];
    for (mode, anchors) in INTEGRITY_SETTINGS {
        let mut base = scenario("five-radar");
        base.config.network.registration.anchors = anchors;
        base.simulation.reference.as_mut().unwrap().count = Some(12);
        for (latency, share, offset) in cases {
            let mut s = base.clone();
            let r = s.simulation.reference.as_mut().unwrap();
            (r.latency_s, r.faulty_share, r.faulty_offset_m) = (latency, share, offset);
            let what = format!("{mode:?} {anchors:?} latency {latency} {share} x {offset} m");
            let mut protection = support::Protection::default();
            let (mut acted, mut wrong) = (0, 0);
            for run in 0..RUNS {
                let (out, solution) = integrity_run(&s, mode, run);
                let i = &solution.integrity;
                acted += usize::from(
                    !i.excluded.is_empty() || i.latency_removed_s != 0.0 || i.withdrawn,
                );
                wrong += support::beyond(&out, &solution).0;
                protection.add(&out, &solution);
            }
            eprintln!(
                "{what}: acted {acted}, beyond 4.5 sigma {wrong}, beyond PL {}/{}",
                protection.exceeded, protection.protected
            );
            assert_eq!(wrong, 0, "{what}: accepted beyond 4.5 sigma");
            assert_eq!(
                protection.exceeded, 0,
                "{what}: beyond the protection level"
            );
            if latency == 0.0 && share == 0.0 {
                assert_eq!(acted, 0, "{what}: the screening acted on fault-free data");
            }
        }
    }
}

/// One pooled group: its mean z² in the band, and out of it 1.5 times off.
fn assert_pooled_honest(what: &str, z2: f64, n: usize) {
    let mut g = Groups::default();
    g.0.insert(what.to_string(), (z2, n));
    g.assert_honest("realism", n);
}

/// docs/ESTIMATOR.md "Data as a real network sends it" (`evidence realism --runs 30`,
/// the seeds 7000 + run): the five-radar network without unique identities, without
/// station track numbers, with 10 % primary-only plots and with its noise configured
/// twice or half the truth but estimated: every estimate accepted, the pooled z of each
/// case honest (600 values), none of the associated plots another aircraft's, the range
/// noise estimated within 3 % in the median. The negative control: the wrong noise
/// configured and believed fails the band either way.
#[test]
#[ignore = "slow Monte Carlo: cargo test --release --test claims -- --ignored"]
fn realistic_data_keeps_the_sigmas_honest() {
    use support::realism::measure;
    const RUNS: u64 = 30;
    let five = scenario("five-radar");
    for (case, mode) in [
        ("identity", Mode::Sequential),
        ("identity-untracked", Mode::Sequential),
        ("primary-untracked", Mode::Sequential),
        ("noise-x2-estimated", Mode::Sequential),
        ("noise-x0.5-estimated", Mode::Sequential),
        ("identity", Mode::Joint),
    ] {
        let what = format!("five-radar {case} {mode:?}");
        let f = measure(&five, case, RUNS, mode);
        eprintln!(
            "{what}: RMS z {:.3}, {} beyond 3.5 sigma, {} of {} associated plots wrong, {} gated of {} pairs",
            f.rms_z(),
            f.beyond,
            f.wrong,
            f.assigned,
            f.gated_pairs,
            f.gated_pairs + f.identity_pairs
        );
        assert_eq!((f.accepted, f.relative), (5 * RUNS as usize, 0), "{what}");
        assert_eq!(f.total, 20 * RUNS as usize, "{what}");
        assert_pooled_honest(&what, f.z2, f.total);
        // A normal z is beyond 3.5 in 0.047 % of draws: 0.3 of 600.
        assert!(f.beyond <= 4, "{what}: {} beyond 3.5 sigma", f.beyond);
        if case.starts_with("identity") {
            // A quarter of the pairs or more come through the association, none wrong.
            assert!(
                f.gated_pairs * 4 >= f.gated_pairs + f.identity_pairs,
                "{what}: {} gated",
                f.gated_pairs
            );
            assert!(f.assigned > 0, "{what}: nothing associated");
            assert_eq!(f.wrong, 0, "{what}: mis-associated plots");
        }
        // Without station track numbers each link keeps 80 % of the pairs it has with
        // every address (issue 38's target; with track numbers 95 % is not met yet).
        if case.ends_with("-untracked") {
            let least = f.kept.iter().copied().fold(f64::INFINITY, f64::min);
            assert!(least >= 0.8, "{what}: a link keeps {least} of its pairs");
        }
        if case.ends_with("-estimated") {
            let median = gridlock::domain::percentile(&f.noise_errors, 0.5).unwrap();
            assert!(
                median <= 0.03,
                "{what}: range noise off by {median} in the median"
            );
        }
    }
    for (case, wrong_way) in [("noise-x2", -1.0), ("noise-x0.5", 1.0)] {
        let f = measure(&five, case, RUNS, Mode::Sequential);
        let mean = f.z2 / f.total as f64;
        eprintln!("five-radar {case}: mean z² {mean:.3} (the negative control)");
        let outside = if wrong_way < 0.0 {
            mean < BAND.0
        } else {
            mean > BAND.1
        };
        assert!(
            outside,
            "{case}: believed wrong noise passes the band ({mean})"
        );
    }
}

/// docs/ESTIMATOR.md "Heights" and the wgs84 rows of "Data as a real network sends it"
/// (`evidence realism --scenario wgs84-paris --runs 10`): flight levels on a day 15 °C
/// warmer than standard put the pooled z of the 80 real flights outside the band and
/// the range offsets' errors up; the configured temperature or the aircraft's own ADS-B
/// heights bring both back. And "Over 40 Monte Carlo runs" of the plain scenario: the
/// pooled z (480 values) in the band, each parameter class's (120) in [0.82, 1.5).
#[test]
#[ignore = "slow Monte Carlo: cargo test --release --test claims -- --ignored"]
fn real_flights_on_a_warm_day_need_their_heights_corrected() {
    use support::realism::measure;
    let paris = scenario("wgs84-paris");
    let range_error = |f: &support::realism::Figures| {
        let p = f.per_param[Param::RangeOffset.slot()];
        p.abs_error / p.n as f64
    };
    let uncorrected = measure(&paris, "heights-uncorrected", 10, Mode::Sequential);
    let mean = uncorrected.z2 / uncorrected.total as f64;
    eprintln!(
        "wgs84-paris heights-uncorrected: mean z² {mean:.3}, range error {:.1} m",
        range_error(&uncorrected)
    );
    assert!(mean > BAND.1, "uncorrected heights pass the band ({mean})");
    for case in ["heights-configured", "heights-adsb"] {
        let f = measure(&paris, case, 10, Mode::Sequential);
        eprintln!(
            "wgs84-paris {case}: RMS z {:.3}, range error {:.1} m",
            f.rms_z(),
            range_error(&f)
        );
        assert_eq!(f.accepted, 30, "{case}");
        assert_pooled_honest(case, f.z2, f.total);
        assert!(
            2.0 * range_error(&f) < range_error(&uncorrected),
            "{case}: range error {} against {}",
            range_error(&f),
            range_error(&uncorrected)
        );
    }
    // Real flights turn: linear time alignment leaves a model error the sigmas do not
    // carry, most in site north. Pooled honest; per class at most 1.5 times optimistic
    // in variance.
    let plain = measure(&paris, "plain", 40, Mode::Sequential);
    assert_eq!(plain.total, 480, "40 runs of 3 radars");
    assert_pooled_honest("wgs84-paris 40 runs", plain.z2, plain.total);
    for p in Param::ALL {
        let x = plain.per_param[p.slot()];
        if x.n > 0 {
            let mean = x.z2 / x.n as f64;
            eprintln!("wgs84-paris 40 runs {}: RMS z {:.3}", p.name(), mean.sqrt());
            assert!(
                (BAND.0..1.5).contains(&mean),
                "{}: mean z² {mean}",
                p.name()
            );
        }
    }
}

/// docs/ESTIMATOR.md "Bias changes" (`evidence changes --runs 10 --step 80`, seeds
/// 9000 + run): an 80 m step of B's range offset, replayed as the service runs, is
/// reported in every run within two windows (a median under 15 minutes); no event in
/// the 30 minutes before it; estimates of windows that do not straddle it within 3.5
/// sigma at about a normal rate.
#[test]
#[ignore = "slow Monte Carlo: cargo test --release --test claims -- --ignored"]
fn a_bias_step_is_reported_and_nothing_before_it() {
    const RUNS: u64 = 10;
    let (s, replay) = support::changes::scenario("five-radar", 0.0, 80.0);
    let f = support::changes::measure(&s, &replay, RUNS, 0.0, 80.0);
    let median = gridlock::domain::percentile(&f.delays_s, 0.5);
    eprintln!(
        "+80 m step: missed {}, delays {:?}, false alarms {}, knock-on {}, {} of {} beyond 3.5 sigma",
        f.missed, f.delays_s, f.false_alarms, f.knock_on, f.clean_beyond, f.clean_total
    );
    assert_eq!(f.missed, 0, "a step not reported");
    assert!(
        f.delays_s.iter().all(|d| *d <= 2.0 * replay.window_s),
        "{:?}",
        f.delays_s
    );
    assert!(median.is_some_and(|m| m < 900.0), "median delay {median:?}");
    assert_eq!(f.false_alarms, 0, "events before the step");
    // 0.047 % of a normal z is beyond 3.5: about 5.5 of the 11 800.
    assert!(f.clean_total > 10_000, "{} compared", f.clean_total);
    assert!(
        f.clean_beyond * 1000 <= f.clean_total,
        "{} of {}",
        f.clean_beyond,
        f.clean_total
    );
}
