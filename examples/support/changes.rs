//! A bias step (or ramp) on radar B, replayed as the service runs: a registration every
//! few data-time seconds over the trailing window, each accepted estimate compared with
//! its baseline. Shared by `evidence changes` (docs/ESTIMATOR.md's table) and
//! tests/claims.rs.

use gridlock::alignment::Observations;
use gridlock::config::Mode;
use gridlock::domain::Datum;
use gridlock::registration::changes::{ChangeDetector, Observed};
use gridlock::registration::{Status, register};
use gridlock::simulate::Scenario;

/// The replay: the window, the change's time from the start, a run's spacing (s).
pub struct Replay {
    pub window_s: f64,
    pub at_s: f64,
    pub every_s: f64,
}

/// What `runs` replays found.
#[derive(Default)]
pub struct Figures {
    /// The delay from the change to its first event, of each run that reported it.
    pub delays_s: Vec<f64>,
    pub missed: usize,
    /// Events before the change.
    pub false_alarms: usize,
    /// Events after it other than B's range offset: a correlated parameter, or a radar
    /// registered against B while B's estimate is a mixture.
    pub knock_on: usize,
    pub compared: usize,
    /// Accepted absolute parameters of windows wholly before or after the change, and
    /// those beyond 3.5 sigma of the truth in force.
    pub clean_total: usize,
    pub clean_beyond: usize,
}

/// The scenario `name` with B's range offset stepping by `step_m` (over `ramp_s`), and
/// how it is replayed. The five-radar aircraft circle (radius 55-90 km) instead of
/// flying out of coverage, so the network sees them for 90 minutes; wgs84-paris's real
/// flights last 20 minutes: a shorter window, the step halfway.
pub fn scenario(name: &str, ramp_s: f64, step_m: f64) -> (Scenario, Replay) {
    let mut s = super::scenario(name);
    let replay = if name == "five-radar" {
        s.simulation.duration_s = 5400.0;
        for (k, t) in s.simulation.target.iter_mut().enumerate() {
            t.kind = "turning".into();
            t.turn_rate_deg_s = if k % 2 == 0 { 0.15 } else { -0.25 } + 0.005 * k as f64;
        }
        Replay {
            window_s: 900.0,
            at_s: 2700.0,
            every_s: 60.0,
        }
    } else {
        Replay {
            window_s: 300.0,
            at_s: s.simulation.duration_s / 2.0,
            every_s: 30.0,
        }
    };
    s.config.network.registration.window_s = replay.window_s;
    let text = format!(
        "radar = \"B\"\nat_s = {}\nramp_s = {ramp_s}\nrange_offset_m = {step_m}\n",
        replay.at_s
    );
    s.simulation.change = vec![toml::from_str(&text).expect("change")];
    (s, replay)
}

/// `runs` replays (seeds `9000 + run`) of a scenario made by [`scenario`].
pub fn measure(s: &Scenario, replay: &Replay, runs: u64, ramp_s: f64, step_m: f64) -> Figures {
    let mut f = Figures::default();
    let threshold = s.config.network.registration.bias_change_sigmas;
    for run in 0..runs {
        let out = s.run_seeded(9000 + run);
        let start = s.span().0;
        let mut detector = ChangeDetector::new(threshold, replay.window_s);
        let mut detected = None;
        let mut t = start + replay.window_s;
        let mut run_id = 0;
        while t <= start + s.simulation.duration_s {
            run_id += 1;
            let upto = out.plots.partition_point(|p| p.time_s <= t);
            let refs = out.references.partition_point(|r| r.time_s <= t);
            let obs = Observations::collect(
                &s.config.network,
                &out.plots[..upto],
                &out.references[..refs],
                replay.window_s,
            );
            let solution = register(&s.config.network, &obs, Mode::Sequential, None);
            let since_s = t - start;
            // Windows wholly before or after the change: the truth is one bias.
            let clean = since_s < replay.at_s || since_s - replay.window_s >= replay.at_s + ramp_s;
            let mut truth = out.truth.clone();
            if since_s >= replay.at_s {
                truth.radars.get_mut("B").expect("B").range_offset_m += step_m;
            }
            for (i, e) in solution.estimates.iter().enumerate() {
                if e.status != Status::Accepted {
                    continue;
                }
                if clean && e.datum == Some(Datum::Absolute) {
                    for err in truth.compare(e) {
                        f.clean_total += 1;
                        f.clean_beyond += usize::from(err.normalized().abs() > 3.5);
                    }
                }
                let c = detector.observe(i, Observed::of(e, Some(t)));
                f.compared += c.sigmas.len();
                for ch in c.changes(run_id) {
                    let real =
                        ch.radar == "B" && ch.param == "range_offset_m" && since_s >= replay.at_s;
                    if real && detected.is_none() {
                        detected = Some(since_s - replay.at_s);
                    } else if since_s < replay.at_s {
                        f.false_alarms += 1;
                    } else if !real {
                        f.knock_on += 1;
                    }
                }
            }
            t += replay.every_s;
        }
        match detected {
            Some(d) => f.delays_s.push(d),
            None => f.missed += 1,
        }
    }
    f.delays_s.sort_by(f64::total_cmp);
    f
}
