//! A radar's estimate as the registration publishes it: status, datum, biases with
//! their covariance, fit figures and integrity; and the network's solution.

use serde::Serialize;

use super::ResidualSummary;
use super::integrity;
use crate::domain::NoiseFigures;
use crate::domain::params::{BiasCovariance, BiasVector, Datum, Param, ParamValues, correlation};
use crate::network::{Mode, Network};

/// What became of one radar's estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Trustworthy: well conditioned, consistent with the noise model, converged.
    Accepted,
    /// The data cannot separate the parameters (e.g. one short straight route).
    IllConditioned,
    /// Too few pairs, or no registered neighbour.
    InsufficientData,
    /// Residuals far larger than the noise model allows (χ²/dof over the limit, or no
    /// convergence): the model does not fit, the covariance cannot be trusted.
    Inconsistent,
    /// The master had too few reference pairs in this run: its last accepted calibration
    /// (`held_from_run`) is held and the network registered against it.
    Held,
    /// The master has never been calibrated on reference data: its bias is unknown (no
    /// values), and every other estimate is relative to it.
    Uncalibrated,
}

impl std::str::FromStr for Status {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        [
            Status::Accepted,
            Status::IllConditioned,
            Status::InsufficientData,
            Status::Inconsistent,
            Status::Held,
            Status::Uncalibrated,
        ]
        .into_iter()
        .find(|st| st.as_str() == s)
        .ok_or_else(|| format!("unknown status {s:?}"))
    }
}

impl Status {
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Accepted => "accepted",
            Status::IllConditioned => "ill_conditioned",
            Status::InsufficientData => "insufficient_data",
            Status::Inconsistent => "inconsistent",
            Status::Held => "held",
            Status::Uncalibrated => "uncalibrated",
        }
    }
}

/// The name used for GPS/ADS-B reference data as a registration reference.
pub const REFERENCE: &str = "reference";

/// One radar's result: the one estimate model the runner holds, storage maps to rows
/// and the API serves (its JSON is this struct's).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct RadarEstimate {
    pub radar: String,
    /// The radar (or `"reference"`) it was registered against; `null` for a fixed master.
    pub reference: Option<String>,
    pub status: Status,
    /// `null` for a parameter without data (not estimated, or no solve).
    pub params: ParamValues,
    /// Standard deviations in the estimate's datum.
    pub sigma: ParamValues,
    /// What the values and sigmas are relative to; `null` without values.
    pub datum: Option<Datum>,
    /// For a relative datum: the uncalibrated master it is relative to.
    pub relative_to: Option<String>,
    /// For a held master: the run whose calibration is held.
    pub held_from_run: Option<i64>,
    /// Names of the estimated parameters: the order of `correlation` and `covariance`
    /// (empty when nothing was estimated).
    #[schema(value_type = Vec<String>)]
    pub parameters: Vec<&'static str>,
    pub correlation: Vec<Vec<f64>>,
    /// Absolute covariance of the estimated parameters, edge units (degrees).
    pub covariance: Vec<Vec<f64>>,
    pub pairs: usize,
    pub rejected_pairs: usize,
    pub residual_rms_m: Option<f64>,
    pub chi2_per_dof: Option<f64>,
    pub condition: Option<f64>,
    /// The radar's range and azimuth noise estimated from this run's residuals; `null`
    /// without enough pairs.
    pub noise: Option<NoiseFigures>,
    /// The standard errors of `noise`.
    pub noise_sigma: Option<NoiseFigures>,
    /// How the pairs were found; `null` without pairs.
    pub association: Option<AssociationFigures>,
    /// The radar's whitened residuals against its link at this estimate
    /// ([`super::attach_residuals`]); `null` without a solved link (a fixed master, no
    /// pairs), where they were not computed (the offline estimate's JSON) and for runs
    /// stored before they were kept.
    pub residuals: Option<ResidualSummary>,
    /// What the absolute datum rests on: the radar whose GPS/ADS-B calibration the
    /// estimate is tied to (itself when calibrated on its own reference pairs, the master
    /// when its calibration is held); in joint mode only a radar with reference pairs
    /// names itself, the others rest on `anchors` together. `null` without values and in
    /// the relative datum.
    pub anchor: Option<String>,
    /// How many radars calibrated on GPS/ADS-B the estimate rests on: in sequential mode
    /// its chain's start, with the anchored neighbours that start was calibrated with
    /// together with its own references (`anchor` is that start); in joint mode every
    /// one of its connected part; 0 in the relative datum.
    pub anchors: usize,
    /// Sequential mode: the anchored neighbours `anchor` was calibrated with, together
    /// with its own references (their links' pairs are in the anchor's own `pairs`,
    /// `residual_rms_m` and `chi2_per_dof`); chained estimates name their anchor's.
    /// Empty otherwise.
    pub anchor_neighbours: Vec<String>,
    /// Sequential mode: links between the radar and its anchor (0 for the anchor itself);
    /// `null` in joint mode and without an anchor.
    pub chain_links: Option<usize>,
    /// The radar's own tests (clock drift, gated share) and what they excluded; `null`
    /// for an estimate that was not accepted before them.
    pub integrity: Option<integrity::RadarIntegrity>,
    /// The values in internal units (radians), zero where not estimated: what
    /// corrections are made of.
    #[serde(skip)]
    #[schema(ignore)]
    pub bias: BiasVector,
    /// Their covariance, internal units.
    #[serde(skip)]
    #[schema(ignore)]
    pub bias_covariance: BiasCovariance,
    /// Sequential mode: the other radars' biases as they were held in this estimate's
    /// solve (an anchor's neighbours at their reference-only estimates, later replaced
    /// by their own together-solves). Its integrity tests read its links there, where
    /// its covariance holds their errors: at the neighbours' final estimates, which
    /// lean on each other, the errors are no longer independent. Not stored.
    #[serde(skip)]
    #[schema(ignore)]
    pub solved_with: Vec<HeldPartner>,
}

/// A radar's bias as it was held in another radar's solve (internal units).
#[derive(Debug, Clone, PartialEq)]
pub struct HeldPartner {
    pub radar: usize,
    pub bias: BiasVector,
}

/// How an estimate's pairs were found: by address, or by association (per link in
/// sequential mode; over all of the radar's links in joint mode).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct AssociationFigures {
    pub identity_pairs: usize,
    pub gated_pairs: usize,
    /// Tracklets left unpaired because more than one candidate fitted.
    pub ambiguous_rejected: usize,
    /// Estimated share of associated tracklets that are another aircraft; `null` where
    /// nothing was associated.
    pub misassociation_rate: Option<f64>,
}

/// The estimates of one registration run, one per configured radar, in config order.
#[derive(Debug, Clone, Serialize)]
pub struct NetworkSolution {
    pub mode: Mode,
    pub estimates: Vec<RadarEstimate>,
    /// What the configuration itself makes doubtful (the flat frame over long baselines).
    pub warnings: Vec<String>,
    /// What testing the GPS/ADS-B references against the radars found and excluded.
    pub integrity: integrity::ReferenceIntegrity,
}

impl NetworkSolution {
    /// What its tests found, one sentence each: the references' findings, then each
    /// radar taken out.
    pub fn integrity_notes(&self) -> Vec<String> {
        let mut notes = self.integrity.notes();
        notes.extend(
            self.estimates
                .iter()
                .filter_map(|e| e.integrity.as_ref().and_then(|t| t.note(&e.radar))),
        );
        notes
    }
}

/// The master's last accepted calibration against reference data, held in force while
/// its references are missing.
#[derive(Debug, Clone)]
pub struct HeldCalibration {
    pub run_id: i64,
    pub parameters: Vec<Param>,
    pub bias: BiasVector,
    /// Absolute, internal units.
    pub covariance: BiasCovariance,
}

impl RadarEstimate {
    /// An estimate without values (nothing solved).
    pub(super) fn new(
        network: &Network,
        radar: usize,
        reference: Option<String>,
        status: Status,
    ) -> Self {
        RadarEstimate {
            radar: network.radars[radar].id.clone(),
            reference,
            status,
            params: ParamValues::default(),
            sigma: ParamValues::default(),
            datum: None,
            relative_to: None,
            held_from_run: None,
            parameters: Vec::new(),
            correlation: Vec::new(),
            covariance: Vec::new(),
            pairs: 0,
            rejected_pairs: 0,
            residual_rms_m: None,
            chi2_per_dof: None,
            condition: None,
            noise: None,
            noise_sigma: None,
            association: None,
            residuals: None,
            anchor: None,
            anchors: 0,
            anchor_neighbours: Vec::new(),
            chain_links: None,
            integrity: None,
            bias: BiasVector::zeros(),
            bias_covariance: BiasCovariance::zeros(),
            solved_with: Vec::new(),
        }
    }

    /// The master's held calibration, as this run's estimate of it.
    pub(super) fn held(network: &Network, radar: usize, held: &HeldCalibration) -> Self {
        let mut est = RadarEstimate::new(network, radar, Some(REFERENCE.to_string()), Status::Held);
        est.set_estimate(
            &held.parameters,
            held.bias,
            held.covariance,
            Datum::Absolute,
        );
        est.held_from_run = Some(held.run_id);
        est.anchored_on(network, &ChainAnchor::at(radar, Vec::new()));
        est
    }

    /// Records what the estimate's datum rests on (see [`RadarEstimate::anchor`]).
    pub(super) fn anchored_on(&mut self, network: &Network, anchor: &ChainAnchor) {
        self.anchor = Some(network.radars[anchor.radar].id.clone());
        self.anchors = 1 + anchor.neighbours.len();
        self.anchor_neighbours = anchor
            .neighbours
            .iter()
            .map(|&r| network.radars[r].id.clone())
            .collect();
        self.chain_links = Some(anchor.links);
    }

    /// Fills the values of the estimated parameters from a bias and its covariance in
    /// the given datum.
    pub(super) fn set_estimate(
        &mut self,
        estimated: &[Param],
        bias: BiasVector,
        cov: BiasCovariance,
        datum: Datum,
    ) {
        let sigma = BiasVector::from_fn(|i, _| cov[(i, i)].max(0.0).sqrt());
        let present = |p: Param| estimated.contains(&p);
        self.bias = bias;
        self.bias_covariance = cov;
        self.params = ParamValues::from_internal(&bias, present);
        self.sigma = ParamValues::from_internal(&sigma, present);
        self.datum = Some(datum);
        self.parameters = estimated.iter().map(|p| p.name()).collect();
        let est = estimated;
        self.covariance = est
            .iter()
            .map(|a| {
                est.iter()
                    .map(|b| finite_or_zero(cov[(a.slot(), b.slot())] * a.to_edge() * b.to_edge()))
                    .collect()
            })
            .collect();
        self.correlation = correlation(&self.covariance);
    }
}

impl RadarEstimate {
    /// The estimated parameters, in the order of `covariance`.
    pub fn estimated(&self) -> impl Iterator<Item = Param> + '_ {
        self.parameters.iter().filter_map(|n| Param::named(n))
    }

    /// Sets `bias` and `bias_covariance` from the edge-unit values and covariance: the
    /// estimate as storage keeps it (edge units), so that an estimate just stored and the
    /// same one read back correct plots alike, to the last bit.
    pub fn internal_from_edge(&mut self) {
        self.bias = self.params.to_internal();
        let mut covariance = BiasCovariance::zeros();
        let estimated: Vec<Param> = self.estimated().collect();
        for (a, pa) in estimated.iter().enumerate() {
            for (b, pb) in estimated.iter().enumerate() {
                if let Some(v) = self.covariance.get(a).and_then(|row| row.get(b)) {
                    covariance[(pa.slot(), pb.slot())] = v / (pa.to_edge() * pb.to_edge());
                }
            }
        }
        self.bias_covariance = covariance;
    }

    /// This estimate as the master's calibration to hold while its references are
    /// missing: only an accepted, absolute calibration against reference data.
    pub fn held_calibration(&self, run_id: i64) -> Option<HeldCalibration> {
        let calibrated = self.status == Status::Accepted
            && self.datum == Some(Datum::Absolute)
            && self.reference.as_deref() == Some(REFERENCE);
        calibrated.then(|| HeldCalibration {
            run_id,
            parameters: self.estimated().collect(),
            bias: self.bias,
            covariance: self.bias_covariance,
        })
    }
}

pub(super) fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

/// The start of a registered radar's chain.
#[derive(Debug, Clone)]
pub(super) struct ChainAnchor {
    /// The radar calibrated on GPS/ADS-B the chain starts from.
    pub(super) radar: usize,
    /// Links between it and the registered radar.
    pub(super) links: usize,
    /// The anchored neighbours the start was calibrated with, together with its own
    /// references.
    pub(super) neighbours: Vec<usize>,
}

impl ChainAnchor {
    /// The start itself.
    pub(super) fn at(radar: usize, neighbours: Vec<usize>) -> ChainAnchor {
        ChainAnchor {
            radar,
            links: 0,
            neighbours,
        }
    }
}
