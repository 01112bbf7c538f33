//! The least squares registration method: a weighted Gauss-Newton adjustment of the
//! seed's objective f = Σ (P_i² + Q_i²), generalised to any set of links (subject radar
//! against a reference radar or against GPS/ADS-B reference data) and any set of free
//! radars. Sequential registration is one free radar against a fixed neighbour; joint
//! registration is every radar at once.
//!
//! Each pair's residual is taken in the local east/north plane and weighted by the
//! inverse of the sum of both position covariances (the subject plot's, and the
//! interpolated reference's). A Cauchy-weighted first pass finds the outliers, a χ² gate
//! removes them, and a plain weighted solve on the inliers gives the estimate and its
//! covariance.
//!
//! Layout, in the order a solve uses them (all `impl Problem`):
//! - `pairs`: a link's subject plots matched in time with its reference's samples;
//! - `locate`: plots placed in the common frame at given biases;
//! - `evaluate`: one pair's residual, covariance and Jacobians;
//! - `passes`: every pair into the normal equations (in full, or fused against a fixed
//!   reference);
//! - `solve`: Gauss-Newton, its stages and the χ² gate;
//! - `covariance`: the sandwich covariance and a chain's inherited uncertainty;
//! - `residuals`: what the residuals say of the noise;
//! - `reference_fit`, `cross_fit`, `subject_sums`: the integrity tests' sums per target
//!   and per link side, at fixed biases.

use std::sync::Arc;

use nalgebra::{DMatrix, Matrix6x2};
use rayon::prelude::*;

use crate::alignment::{Groups, Observations};
use crate::domain::params::{BiasCovariance, BiasVector, N_PARAMS, Param};
use crate::network::{Network, RegistrationConfig, Weighting};
use crate::registration::sparse::Layout;

mod covariance;
mod cross_fit;
mod evaluate;
mod locate;
mod pairs;
mod passes;
mod reference_fit;
mod residuals;
mod single;
mod solve;
mod subject_sums;
pub use cross_fit::{CrossFit, CrossFits};
pub use reference_fit::TargetFit;
pub use subject_sums::{LinkSide, SubjectSums};

/// Pairs (or plots) a task takes in a pass over one link (a fixed size: the same
/// reason).
const PAIRS_A_TASK: usize = 8192;

/// What a subject radar's plots are compared with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Radar(usize),
    Reference,
}

impl Source {
    /// The radar, when the source is one.
    pub fn radar(self) -> Option<usize> {
        match self {
            Source::Radar(r) => Some(r),
            Source::Reference => None,
        }
    }
}

/// A (subject, reference) pairing whose plots enter the objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Link {
    pub subject: usize,
    pub reference: Source,
}

/// Inlier counts and fit figures of one link.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LinkStats {
    pub pairs: usize,
    /// Of the pairs, those whose plots association paired (not an address).
    pub gated: usize,
    pub rejected: usize,
    /// Σ |residual|², m².
    pub sum_sq_m2: f64,
    /// Σ residualᵀ S⁻¹ residual.
    pub chi2: f64,
}

impl LinkStats {
    fn add(&mut self, other: &LinkStats) {
        self.pairs += other.pairs;
        self.gated += other.gated;
        self.rejected += other.rejected;
        self.sum_sq_m2 += other.sum_sq_m2;
        self.chi2 += other.chi2;
    }
}

/// ∂(a radar's six bias slots)/∂(range noise m, azimuth noise rad) of each of its plots:
/// what a chained estimate needs to account for plots used twice.
/// Kept in single precision, and only for the plots the estimate used (the others' is
/// zero: an anchor on 10 % ADS-B uses a tenth of its plots): it is kept for every
/// registered radar that a chain may still start from, and only ever enters a
/// correlation term of a covariance.
#[derive(Debug, Clone, Default)]
pub struct PlotSensitivity {
    /// Per plot, its row in `rows`, or [`PlotSensitivity::UNUSED`].
    index: Vec<u32>,
    rows: Vec<[f32; 12]>,
}

impl PlotSensitivity {
    const UNUSED: u32 = u32::MAX;

    fn of(sum: SensitivitySum) -> PlotSensitivity {
        PlotSensitivity {
            index: sum.index,
            rows: sum
                .rows
                .par_iter()
                .with_min_len(PAIRS_A_TASK)
                .map(|m| std::array::from_fn(|i| m[i] as f32))
                .collect(),
        }
    }

    /// Plot `k`'s, when the estimate used it.
    pub fn get(&self, k: usize) -> Option<Matrix6x2<f64>> {
        let row = *self.index.get(k)?;
        let m = self.rows.get(row as usize)?;
        Some(Matrix6x2::from_iterator(m.iter().map(|v| f64::from(*v))))
    }
}

/// A [`PlotSensitivity`] while it is summed (in double precision): a row for each plot
/// some pair used, in the order they were first met.
struct SensitivitySum {
    index: Vec<u32>,
    rows: Vec<Matrix6x2<f64>>,
}

impl SensitivitySum {
    fn new(plots: usize) -> SensitivitySum {
        SensitivitySum {
            index: vec![PlotSensitivity::UNUSED; plots],
            rows: Vec::new(),
        }
    }

    fn add(&mut self, plot: u32, u: &Matrix6x2<f64>) {
        let row = &mut self.index[plot as usize];
        if *row == PlotSensitivity::UNUSED {
            *row = u32::try_from(self.rows.len()).expect("fewer than 2³² plots a radar");
            self.rows.push(*u);
        } else {
            self.rows[*row as usize] += u;
        }
    }
}

/// The registered reference radar of a chained (sequential) estimate.
#[derive(Debug, Clone, Copy)]
pub struct Upstream<'u> {
    pub radar: usize,
    /// Its absolute covariance.
    pub covariance: &'u BiasCovariance,
    /// Its estimate's sensitivity to its own plots (absent for a fixed master).
    pub sensitivity: Option<&'u PlotSensitivity>,
}

/// The absolute covariance of a single-radar estimate, to first order in every plot's
/// noise: this link's own plots, the reference's uncertainty carried down the chain, and
/// the correlation between the two where the reference's plots were used for both.
#[derive(Debug, Clone)]
pub struct ChainCovariance {
    pub covariance: BiasCovariance,
    /// Absent when the solve was told no chain can start from the subject.
    pub sensitivity: Option<PlotSensitivity>,
}

/// Whether a radar may still be chained to a single-radar solve's subject, and so
/// needs the subject estimate's sensitivity to its own plots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Downstream {
    /// Some radar not yet registered may be chained to it: the sensitivity is kept.
    MayChain,
    /// None can: the sensitivity is neither formed nor kept (a single link then folds
    /// its subject plots' noise pair by pair, each plot being in one pair).
    None,
}

impl Downstream {
    pub fn when(may_chain: bool) -> Downstream {
        if may_chain {
            Downstream::MayChain
        } else {
            Downstream::None
        }
    }
}

/// The result of one adjustment.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Every radar's bias; free radars at their estimate.
    pub params: Vec<BiasVector>,
    /// Per radar, the covariance of its free slots from this adjustment's data alone,
    /// scaled by max(1, χ²/dof) (zero for fixed radars): only these blocks are reported,
    /// so only these are computed.
    pub covariance: Vec<BiasCovariance>,
    /// For each fixed reference radar: ∂(unknowns)/∂(its six slots), to carry its own
    /// uncertainty into the estimate (one free radar: only those with an uncertainty
    /// to carry, a non-zero covariance or a plot sensitivity).
    pub sensitivity: Vec<(usize, DMatrix<f64>)>,
    /// Per radar: the condition number of its scaled information matrix (one free
    /// radar), or of its marginal covariance block as a correlation matrix (several);
    /// 1 for fixed radars.
    pub condition: Vec<f64>,
    pub links: Vec<LinkStats>,
    pub chi2_per_dof: f64,
    pub converged: bool,
    /// Present for single-link, single-radar problems (sequential registration).
    pub chain: Option<ChainCovariance>,
    /// Passes over its pairs the adjustment made (the figure its time scales with); a
    /// start stage's over a large link's sample (`START_PAIRS`) count as one each.
    pub passes: usize,
}

#[derive(Debug, Clone)]
struct Block {
    offset: usize,
    slots: Vec<usize>,
}

/// One adjustment problem over a fixed set of links and free radars.
#[derive(Clone)]
pub struct Problem<'a> {
    network: &'a Network,
    obs: &'a Observations,
    links: Vec<Link>,
    blocks: Vec<Option<Block>>,
    n_unknowns: usize,
    weighting: Weighting,
    estimates_time: bool,
    /// The normal equations' pattern over the links.
    layout: Arc<Layout>,
}

impl<'a> Problem<'a> {
    pub fn new(
        network: &'a Network,
        obs: &'a Observations,
        links: Vec<Link>,
        free: &[usize],
        weighting: Weighting,
    ) -> Problem<'a> {
        let mut blocks = vec![None; network.radars.len()];
        let mut offset = 0;
        for &r in free {
            let slots: Vec<usize> = network.radars[r]
                .estimate
                .params()
                .map(Param::slot)
                .collect();
            let n = slots.len();
            blocks[r] = Some(Block { offset, slots });
            offset += n;
        }
        let estimates_time = free
            .iter()
            .any(|&r| network.radars[r].estimate.estimates_time());
        let slot_map = |r: usize| slot_map(&blocks, r);
        let scatter = links
            .iter()
            .map(|link| {
                let maps = [
                    slot_map(link.subject),
                    match link.reference {
                        Source::Radar(r) => slot_map(r),
                        Source::Reference => [None; N_PARAMS],
                    },
                ];
                (0..12)
                    .filter_map(|k| maps[k / 6][k % 6].map(|gi| (k, gi)))
                    .collect()
            })
            .collect();
        let layout = Arc::new(Layout::new(offset, scatter));
        Problem {
            network,
            obs,
            links,
            blocks,
            n_unknowns: offset,
            weighting,
            estimates_time,
            layout,
        }
    }

    fn reg(&self) -> &RegistrationConfig {
        &self.network.registration
    }

    /// Whether link `li` is frozen in a solve: its reference does not move (a fixed radar
    /// or reference data) and no time offset is estimated (which would move the pairs).
    fn frozen(&self, li: usize) -> bool {
        let fixed = match self.links[li].reference {
            Source::Radar(r) => self.blocks[r].is_none(),
            Source::Reference => true,
        };
        fixed && !self.estimates_time
    }

    fn time_offset(params: &[BiasVector], source: Source) -> f64 {
        match source {
            Source::Radar(r) => params[r][Param::TimeOffset.slot()],
            Source::Reference => 0.0,
        }
    }

    fn reference_times(&self, source: Source) -> (&[f64], &Groups) {
        match source {
            Source::Radar(r) => (&self.obs.radars[r].times, &self.obs.radars[r].by_target),
            Source::Reference => (&self.obs.reference.times, &self.obs.reference.by_target),
        }
    }

    /// Scatter map of one radar's six slots into the unknown vector.
    fn slot_map(&self, radar: usize) -> [Option<usize>; N_PARAMS] {
        slot_map(&self.blocks, radar)
    }
}

/// Scatter map of one radar's six slots into the unknown vector.
fn slot_map(blocks: &[Option<Block>], radar: usize) -> [Option<usize>; N_PARAMS] {
    let mut m = [None; N_PARAMS];
    if let Some(b) = &blocks[radar] {
        for (k, &slot) in b.slots.iter().enumerate() {
            m[slot] = Some(b.offset + k);
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alignment::ObservationsBuilder;
    use crate::domain::Plot;
    use nalgebra::Vector3;
    use pairs::START_PAIRS;

    fn network() -> Network {
        crate::network::test_network(&["A", "B"], Default::default())
    }

    /// Exact plots of targets on a grid, seen by both radars at the same instants.
    fn observations(network: &Network, bias_b: &BiasVector) -> Observations {
        observations_every(network, bias_b, 30, 4.0)
    }

    /// [`observations`] with `scans` plots a target, `period_s` apart.
    fn observations_every(
        network: &Network,
        bias_b: &BiasVector,
        scans: usize,
        period_s: f64,
    ) -> Observations {
        let mut b = ObservationsBuilder::new(2);
        for (k, (x, y)) in [
            (20e3, 40e3),
            (60e3, -30e3),
            (40e3, 70e3),
            (-10e3, 20e3),
            (100e3, 50e3),
        ]
        .into_iter()
        .enumerate()
        {
            for i in 0..scans {
                let t = 1000.0 + period_s * i as f64;
                let p = Vector3::new(x + 200.0 * (t - 1000.0), y - 100.0 * (t - 1000.0), 0.0);
                for (radar, bias) in [(0, BiasVector::zeros()), (1, *bias_b)] {
                    let site = &network.radars[radar].site;
                    let (range, az) = site.observe(bias[2], bias[3], &p);
                    b.plot(&Plot {
                        radar: crate::domain::RadarIdx(radar),
                        time_s: t,
                        range_m: range + bias[0],
                        azimuth_rad: az + bias[1],
                        target: Some(format!("t{k}").into()),
                        height: None,
                        mode3a: None,
                        track: None,
                        detection: None,
                    });
                }
            }
        }
        b.finish(1e6)
    }

    /// B's biases in the seed's example.
    fn seed_truth() -> BiasVector {
        BiasVector::from_column_slice(&[400.0, 0.004, -120.0, 75.0, 0.0, 0.0])
    }

    /// B, free, against A.
    fn b_against_a<'a>(network: &'a Network, obs: &'a Observations) -> Problem<'a> {
        let link = Link {
            subject: 1,
            reference: Source::Radar(0),
        };
        Problem::new(network, obs, vec![link], &[1], Weighting::Covariance)
    }

    #[test]
    fn recovers_the_seed_parameters_from_exact_plots() {
        let network = network();
        let truth = seed_truth();
        let obs = observations(&network, &truth);
        let problem = b_against_a(&network, &obs);
        let out = problem.solve(&[BiasVector::zeros(); 2], &[], Downstream::None);
        assert!(out.converged);
        assert!(out.passes <= 8, "{} passes", out.passes);
        assert_eq!(out.links[0].pairs, 150);
        assert_eq!(out.links[0].rejected, 0);
        for i in 0..4 {
            assert!(
                (out.params[1][i] - truth[i]).abs() <= 1e-7 * truth[i].abs(),
                "{i}"
            );
        }
        assert!(out.chi2_per_dof < 1e-12);
        // The covariance is the inverse information (no noise inflation below χ²/dof = 1).
        let info = problem.information(&out.params);
        let inv = problem.radar_covariance(1, &info.try_inverse().unwrap());
        assert!((out.covariance[1] - inv).norm() <= 1e-6 * inv.norm());
    }

    #[test]
    fn a_large_link_starts_on_a_sample_and_lands_on_the_same_minimum() {
        // 5 targets × 2 000 scans: every pair paired, at least twice START_PAIRS, so the
        // start stages run on every third pair; beside it a link with no pairs at all
        // (no reference data), which a sample must leave empty.
        let network = network();
        let truth = seed_truth();
        let obs = observations_every(&network, &truth, 2000, 0.2);
        let links = vec![
            Link {
                subject: 1,
                reference: Source::Radar(0),
            },
            Link {
                subject: 1,
                reference: Source::Reference,
            },
        ];
        let problem = Problem::new(&network, &obs, links, &[1], Weighting::Covariance);
        let out = problem.solve(&[BiasVector::zeros(); 2], &[], Downstream::None);
        assert!(out.converged);
        assert_eq!(out.links[0].pairs, 10_000);
        assert!(out.links[0].pairs >= 2 * START_PAIRS);
        assert_eq!(out.links[1].pairs, 0);
        assert!(out.passes <= 8, "{} passes", out.passes);
        for i in 0..4 {
            assert!(
                (out.params[1][i] - truth[i]).abs() <= 1e-7 * truth[i].abs(),
                "{i}: {} against {}",
                out.params[1][i],
                truth[i]
            );
        }
    }

    #[test]
    fn a_far_start_lands_within_a_thousandth_of_a_sigma_of_exact_biases() {
        // From far away (a 1.5° north error bends 100 km ranges by tens of metres) the
        // stages take several Gauss-Newton steps, each stopping on its tolerance or its
        // contraction: together they must still land on the minimum, for exact plots the
        // truth (the stopping rule itself: the test beside).
        let network = network();
        let truth =
            BiasVector::from_column_slice(&[2500.0, 1.5f64.to_radians(), -800.0, 600.0, 0.0, 0.0]);
        let obs = observations(&network, &truth);
        let problem = b_against_a(&network, &obs);
        let out = problem.solve(&[BiasVector::zeros(); 2], &[], Downstream::None);
        assert!(out.converged);
        assert_eq!(out.links[0].pairs, 150);
        for i in 0..4 {
            let sigma = out.covariance[1][(i, i)].sqrt();
            let error = (out.params[1][i] - truth[i]).abs();
            assert!(
                error <= 1e-3 * sigma,
                "slot {i}: error {error:e}, sigma {sigma:e}"
            );
        }
    }

    #[test]
    fn a_subject_no_chain_follows_gets_the_same_covariance_without_a_sensitivity() {
        let network = network();
        let truth = seed_truth();
        let obs = observations(&network, &truth);
        let problem = b_against_a(&network, &obs);
        let start = [BiasVector::zeros(); 2];
        let kept = problem.solve(&start, &[], Downstream::MayChain);
        let folded = problem.solve(&start, &[], Downstream::None);
        assert_eq!(kept.params, folded.params);
        let (kept, folded) = (kept.chain.unwrap(), folded.chain.unwrap());
        // The subject's plot noise folded pair by pair, not summed by plot: the same
        // covariance but for the order of the sums.
        let scale = kept.covariance.norm();
        assert!(scale > 0.0);
        assert!((kept.covariance - folded.covariance).norm() <= 1e-12 * scale);
        let sensitivity = kept.sensitivity.expect("kept for a chain");
        assert!((0..150).all(|k| sensitivity.get(k).is_some()));
        assert!(folded.sensitivity.is_none());
    }

    #[test]
    fn a_reference_with_no_uncertainty_adds_nothing_and_one_with_some_adds_it() {
        // A fixed master in its own datum carries nothing: its cross terms are not
        // formed. One with a vanishing covariance takes the carrying path: the same
        // figures; one with a real covariance adds it through those terms.
        let network = network();
        let truth = seed_truth();
        let obs = observations(&network, &truth);
        let problem = b_against_a(&network, &obs);
        let start = [BiasVector::zeros(); 2];
        let covariance = |variance: f64| BiasCovariance::from_diagonal_element(variance);
        let with = |c: &BiasCovariance| {
            let up = [Upstream {
                radar: 0,
                covariance: c,
                sensitivity: None,
            }];
            let out = problem.solve(&start, &up, Downstream::None);
            (out.sensitivity.len(), out.chain.unwrap().covariance)
        };
        let (none, exact) = with(&covariance(0.0));
        let (tiny, vanishing) = with(&covariance(1e-300));
        let (some, carried) = with(&covariance(1e-2));
        assert_eq!((none, tiny, some), (0, 1, 1));
        let scale = exact.norm();
        assert!(scale > 0.0);
        assert!((exact - vanishing).norm() <= 1e-12 * scale);
        // Every parameter of the subject moves with the master's: its variances grow.
        assert!((0..4).all(|i| carried[(i, i)] > exact[(i, i)] * (1.0 + 1e-9)));
    }

    #[test]
    fn an_outlier_is_gated_and_does_not_move_the_estimate() {
        let network = network();
        let truth = seed_truth();
        let mut obs = observations(&network, &truth);
        // One B plot 5 km off in range: a mis-association.
        obs.radars[1].samples[7].range_m += 5000.0;
        let problem = b_against_a(&network, &obs);
        let out = problem.solve(&[BiasVector::zeros(); 2], &[], Downstream::None);
        assert_eq!(out.links[0].rejected, 1);
        // Converged to 1e-4 of a sigma (about 5 m here): the outlier moves nothing.
        assert!(
            (out.params[1][0] - truth[0]).abs() < 1e-3,
            "{:?}",
            out.params[1]
        );
    }
}
