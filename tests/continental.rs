//! Continental networks (`[simulation.grid]`): GPS/ADS-B anchors every radar that has
//! enough reference pairs, chains only fill the gaps, and every estimate says what its
//! datum rests on. A 3 x 4 grid of the continental scenario keeps each test short.

mod common;

use gridlock::config::Mode;
use gridlock::domain::params::Datum;
use gridlock::registration::{RadarEstimate, Status, initial_priors, register_network};
use gridlock::simulate::{Scenario, SimOutput};

/// The continental scenario cut to `rows` x `cols`, with this equipage and anchoring.
fn grid(rows: i64, cols: i64, adsb_share: f64, anchors: &str) -> Scenario {
    let path = "config/scenarios/continental-25.toml";
    let mut t: toml::Table = std::fs::read_to_string(path).unwrap().parse().unwrap();
    let g = t["simulation"]["grid"].as_table_mut().unwrap();
    g.insert("rows".into(), rows.into());
    g.insert("cols".into(), cols.into());
    g.insert("adsb_share".into(), adsb_share.into());
    g.insert("aircraft_per_radar".into(), 40.0.into());
    t["registration"]
        .as_table_mut()
        .unwrap()
        .insert("anchors".into(), anchors.into());
    t["simulation"]
        .as_table_mut()
        .unwrap()
        .insert("duration_s".into(), 600.0.into());
    Scenario::parse(&toml::to_string(&t).unwrap(), path, None).unwrap()
}

/// Every accepted, absolute estimate within 4.5 sigmas of the truth (each parameter: a
/// false failure about once in 10⁵ tests).
fn assert_honest(out: &SimOutput, estimates: &[RadarEstimate]) {
    for e in estimates {
        assert_eq!(e.status, Status::Accepted, "{}: {:?}", e.radar, e.status);
        assert_eq!(e.datum, Some(Datum::Absolute), "{}", e.radar);
        for x in out.truth.compare(e) {
            assert!(
                x.normalized().abs() < 4.5,
                "{} {}: error {} with sigma {}",
                e.radar,
                x.param.name(),
                x.error(),
                x.sigma
            );
        }
    }
}

#[test]
fn every_radar_with_reference_pairs_is_anchored_on_them_in_both_modes() {
    let s = grid(3, 4, 0.3, "every");
    let out = s.run();
    let sequential = common::solve(&s, &out, Mode::Sequential).estimates;
    assert_honest(&out, &sequential);
    let anchored: Vec<&RadarEstimate> = sequential
        .iter()
        .filter(|e| e.reference.as_deref() == Some("reference"))
        .collect();
    // A third of the aircraft report ADS-B: every radar sees enough of them.
    assert_eq!(anchored.len(), 12);
    for e in &anchored {
        assert_eq!(e.anchor.as_deref(), Some(e.radar.as_str()));
        // Calibrated on its references together with anchored neighbours (at most
        // `anchor_neighbours`, 2 by default), each resting on its own.
        assert!((2..=3).contains(&e.anchors), "{}: {}", e.radar, e.anchors);
        // It names them: other anchored radars, each once.
        assert_eq!(e.anchor_neighbours.len() + 1, e.anchors, "{}", e.radar);
        for n in &e.anchor_neighbours {
            assert_ne!(n, &e.radar);
            assert!(anchored.iter().any(|a| &a.radar == n), "{}: {n}", e.radar);
        }
        let mut distinct = e.anchor_neighbours.clone();
        distinct.dedup();
        assert_eq!(distinct.len(), e.anchor_neighbours.len());
        assert_eq!(e.chain_links, Some(0));
    }
    let joint = common::solve(&s, &out, Mode::Joint).estimates;
    assert_honest(&out, &joint);
    for e in &joint {
        // One connected network, every radar's reference pairs in the one adjustment.
        assert_eq!(e.anchors, 12, "{}", e.radar);
        assert!(e.anchor_neighbours.is_empty(), "{}", e.radar);
        assert_eq!(e.anchor.as_deref(), Some(e.radar.as_str()));
        assert_eq!(e.chain_links, None);
    }
}

/// Sequential mode with few ADS-B aircraft: an anchor calibrated on its references
/// together with its anchored neighbours is more precise than on its references alone,
/// and as honest; with `anchor_neighbours = 0` it rests on its references only.
#[test]
fn neighbours_add_their_information_to_an_anchor() {
    let mut s = grid(3, 4, 0.1, "every");
    let out = s.run();
    let together = common::solve(&s, &out, Mode::Sequential).estimates;
    s.config.network.registration.anchor_neighbours = 0;
    let alone = common::solve(&s, &out, Mode::Sequential).estimates;
    assert_honest(&out, &together);
    assert_honest(&out, &alone);
    let mut ratios = Vec::new();
    for (t, a) in together.iter().zip(&alone) {
        assert_eq!(a.reference.as_deref(), Some("reference"), "{}", a.radar);
        assert_eq!((a.anchors, a.chain_links), (1, Some(0)), "{}", a.radar);
        assert!(a.anchor_neighbours.is_empty(), "{}", a.radar);
        assert!(t.anchors >= 2, "{}: {}", t.radar, t.anchors);
        let site = |e: &RadarEstimate| {
            e.sigma
                .site_east_m
                .unwrap()
                .hypot(e.sigma.site_north_m.unwrap())
        };
        // More information never makes it worse (beyond the χ² scaling's wobble).
        assert!(
            site(t) < 1.02 * site(a),
            "{}: {} vs {}",
            t.radar,
            site(t),
            site(a)
        );
        ratios.push(site(t) / site(a));
    }
    ratios.sort_by(f64::total_cmp);
    let median = ratios[ratios.len() / 2];
    // Two neighbours with their own few references: about a tenth off the site sigma
    // (0.88 here; 1 would be no gain).
    assert!(
        median < 0.95,
        "median site sigma ratio {median}: {ratios:?}"
    );
}

#[test]
fn a_master_without_reference_pairs_is_chained_from_an_anchored_radar() {
    let s = grid(3, 4, 0.3, "every");
    let mut out = s.run();
    // No ADS-B inside the master's coverage (and a margin for its site error).
    let master = s.config.network.radars[s.config.network.master].site.origin;
    out.references
        .retain(|r| (r.position - master).xy().norm() > 210_000.0);
    for mode in [Mode::Sequential, Mode::Joint] {
        let estimates = common::solve(&s, &out, mode).estimates;
        assert_honest(&out, &estimates);
        let m = &estimates[s.config.network.master];
        assert_ne!(m.reference.as_deref(), Some("reference"), "{mode:?}");
        assert_ne!(m.anchor.as_deref(), Some(m.radar.as_str()), "{mode:?}");
        if mode == Mode::Sequential {
            assert!(m.chain_links >= Some(1), "{:?}", m.chain_links);
            // It carries its anchor's neighbours, as its anchor names them.
            let anchor = estimates
                .iter()
                .find(|e| Some(e.radar.as_str()) == m.anchor.as_deref())
                .expect("its anchor is in the network");
            assert_eq!(m.anchor_neighbours, anchor.anchor_neighbours);
            assert_eq!(m.anchors, anchor.anchors);
        } else {
            assert!(m.anchors >= 1);
        }
    }
}

#[test]
fn without_any_reference_the_uncalibrated_master_is_the_datum() {
    let s = grid(3, 4, 0.0, "every");
    let out = s.run();
    assert!(out.references.is_empty());
    for mode in [Mode::Sequential, Mode::Joint] {
        let estimates = common::solve(&s, &out, mode).estimates;
        assert_eq!(
            estimates[s.config.network.master].status,
            Status::Uncalibrated
        );
        // Every other radar is registered, against the master's unknown bias.
        let accepted: Vec<&RadarEstimate> = estimates
            .iter()
            .filter(|e| e.status == Status::Accepted)
            .collect();
        assert_eq!(accepted.len(), estimates.len() - 1, "{mode:?}");
        for e in accepted {
            assert_eq!(e.datum, Some(Datum::Relative), "{}", e.radar);
            assert_eq!((e.anchor.as_deref(), e.anchors), (None, 0));
        }
    }
}

#[test]
fn the_seed_method_chains_every_radar_from_the_master() {
    let s = grid(3, 4, 0.3, "master");
    let out = s.run();
    let estimates = common::solve(&s, &out, Mode::Sequential).estimates;
    assert_honest(&out, &estimates);
    for e in &estimates {
        assert_eq!(e.anchor.as_deref(), Some("G0"), "{}", e.radar);
    }
    // G11, the far corner, is three grid steps away: coverage reaches only neighbours.
    let far = estimates.iter().find(|e| e.radar == "G11").unwrap();
    assert!(far.chain_links >= Some(3), "{:?}", far.chain_links);
}

#[test]
fn long_sequential_chains_are_said_in_the_output() {
    let run = |anchors: &str| {
        let s = grid(1, 7, 0.3, anchors);
        let out = s.run();
        let obs = out.observations(&s.config.network);
        register_network(
            &s.config.network,
            &obs,
            Mode::Sequential,
            None,
            &initial_priors(&s.config.network),
        )
    };
    // A line of seven: G6 is six links from the master.
    let seed = run("master");
    let g6 = seed.estimates.iter().find(|e| e.radar == "G6").unwrap();
    assert!(g6.chain_links >= Some(6), "{:?}", g6.chain_links);
    assert!(
        seed.warnings
            .iter()
            .any(|w| w.contains("links from a GPS/ADS-B anchor")),
        "{:?}",
        seed.warnings
    );
    let anchored = run("every");
    assert!(
        !anchored.warnings.iter().any(|w| w.contains("links from")),
        "{:?}",
        anchored.warnings
    );
}

/// The joint adjustment sums its links, its plots' noise and its covariance blocks on
/// every core in fixed pieces and adds them in a fixed order, and sequential mode's
/// anchor solves are pure functions of the reference-only estimates collected in radar
/// order: one thread or two give bit-identical estimates, sigmas and figures.
#[test]
fn estimates_do_not_depend_on_the_thread_count() {
    let s = grid(3, 4, 0.3, "every");
    let out = s.run();
    for mode in [Mode::Joint, Mode::Sequential] {
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| common::solve(&s, &out, mode).estimates)
        };
        let (one, two) = (on(1), on(2));
        assert_eq!(one.len(), two.len());
        for (a, b) in one.iter().zip(&two) {
            // Debug formatting prints every f64 exactly (shortest round-trip form).
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "{mode:?} {}", a.radar);
        }
    }
}
