//! The tables' rows, by name: one struct per table whose fields are its columns, read
//! with sqlx's `FromRow` and written from the same field list, so an insert and a select
//! cannot disagree on a column; and the mapping between those rows and what the service
//! holds ([`StoredEstimate`], [`RunRecord`], [`BiasChange`], [`ReferenceIntegrity`]).

use super::{RunInput, RunRecord, SplitFigures, StorageError, StoredEstimate, Term, Trigger};
use crate::domain::Indicator;
use crate::domain::NoiseFigures;
use crate::domain::params::{BiasCovariance, BiasVector, Datum, Param, ParamValues};
use crate::registration::changes::BiasChange;
use crate::registration::integrity::{
    ExcludedReference, ProtectionLevel, RadarExclusion, RadarIntegrity, ReferenceIntegrity,
};
use crate::registration::{
    AssociationFigures, RESIDUAL_HISTOGRAM_BINS, RadarEstimate, ResidualSummary, Status,
};

/// A stored count as a count: a negative one is corrupt.
pub(super) fn count(n: i64, column: &str) -> Result<usize, StorageError> {
    usize::try_from(n).map_err(|_| StorageError::Corrupt(format!("{column} {n}")))
}

/// A statement assembled from the `table!` declarations' names and this layer's fixed
/// clauses, never from input: sqlx asks that such dynamic SQL be asserted safe.
pub(super) fn statement(sql: &str) -> sqlx::AssertSqlSafe<&str> {
    sqlx::AssertSqlSafe(sql)
}

/// Declares a table's row: a struct of its columns (those the service writes; `id`s are
/// the database's), its one column list, and the insert of a batch of rows.
macro_rules! table {
    ($(#[$doc:meta])* $row:ident in $table:literal { $($field:ident: $ty:ty,)* }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
        pub(super) struct $row {
            $(pub(super) $field: $ty,)*
        }

        impl $row {
            pub(super) const TABLE: &'static str = $table;

            /// The columns, in the struct's order; each as `alias.column` with an alias.
            pub(super) fn columns(alias: Option<&str>) -> String {
                let names: &[&str] = &[$(stringify!($field)),*];
                match alias {
                    None => names.join(", "),
                    Some(a) => names
                        .iter()
                        .map(|n| format!("{a}.{n}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                }
            }

            /// One `INSERT` of all `rows`; there must be one at least.
            pub(super) fn insert<DB: sqlx::Database>(
                rows: impl IntoIterator<Item = Self>,
            ) -> sqlx::QueryBuilder<DB>
            where
                DB::Arguments: Default,
                $($ty: sqlx::Encode<'static, DB> + sqlx::Type<DB>,)*
            {
                let mut q = sqlx::QueryBuilder::new(format!(
                    "INSERT INTO {} ({}) ",
                    $table,
                    Self::columns(None)
                ));
                q.push_values(rows, |mut b, row| {
                    $(b.push_bind(row.$field);)*
                });
                q
            }
        }
    };
}

table! {
    /// A registration run.
    RunRow in "runs" {
        started_at: String,
        finished_at: String,
        mode: String,
        trigger_kind: String,
        plots: i64,
        reference_points: i64,
        data_time: Option<f64>,
        duration_ms: f64,
        accepted: i64,
        epoch: Option<i64>,
        instance: Option<String>,
        split_pairs: Option<i64>,
        split_raw_median_m: Option<f64>,
        split_raw_p95_m: Option<f64>,
        split_corrected_median_m: Option<f64>,
        split_corrected_p95_m: Option<f64>,
    }
}

table! {
    /// One radar's estimate in a run; its parameter names, covariance, anchored
    /// neighbours and residual histogram are rows of their own tables. A parameter's
    /// value and sigma are 0 where it was not estimated (the parameter rows say which).
    EstimateRow in "estimates" {
        run_id: i64,
        radar: String,
        reference_radar: Option<String>,
        status: String,
        pairs: i64,
        rejected_pairs: i64,
        residual_rms_m: Option<f64>,
        chi2_per_dof: Option<f64>,
        condition_number: Option<f64>,
        estimated_at: String,
        range_offset_m: f64,
        azimuth_offset_deg: f64,
        site_east_m: f64,
        site_north_m: f64,
        range_gain: f64,
        time_offset_s: f64,
        range_offset_sigma_m: f64,
        azimuth_offset_sigma_deg: f64,
        site_east_sigma_m: f64,
        site_north_sigma_m: f64,
        range_gain_sigma: f64,
        time_offset_sigma_s: f64,
        datum: Option<String>,
        relative_to: Option<String>,
        held_from_run: Option<i64>,
        noise_range_sigma_m: Option<f64>,
        noise_azimuth_sigma_deg: Option<f64>,
        noise_range_sigma_se_m: Option<f64>,
        noise_azimuth_sigma_se_deg: Option<f64>,
        identity_pairs: Option<i64>,
        gated_pairs: Option<i64>,
        ambiguous_rejected: Option<i64>,
        misassociation_rate: Option<f64>,
        residual_pairs: Option<i64>,
        residual_beyond_gate: Option<i64>,
        residual_mean: Option<f64>,
        residual_sd: Option<f64>,
        residual_outside: Option<i64>,
        anchor: Option<String>,
        anchors: i64,
        chain_links: Option<i64>,
        clock_drift_s_per_h: Option<f64>,
        clock_drift_sigma_s_per_h: Option<f64>,
        gated_share: Option<f64>,
        radar_excluded: Option<String>,
        tested_targets: Option<i64>,
        disputed_targets: Option<i64>,
        protection_state: Option<String>,
        protection_level_m: Option<f64>,
        protection_sigma_m: Option<f64>,
        protection_range_m: Option<f64>,
        protection_hypotheses: Option<i64>,
        protection_source: Option<String>,
        separation_chi2: Option<f64>,
        separation_limit: Option<f64>,
    }
}

table! {
    /// An estimated parameter's name, at its place in the covariance's order.
    ParameterRow in "estimate_parameters" {
        estimate_id: i64,
        position: i64,
        name: String,
    }
}

table! {
    /// One cell of an estimate's covariance (edge units).
    CovarianceRow in "estimate_covariance" {
        estimate_id: i64,
        row_index: i64,
        col_index: i64,
        value: f64,
    }
}

table! {
    /// An anchored neighbour an estimate's anchor was calibrated with.
    NeighbourRow in "estimate_anchor_neighbours" {
        estimate_id: i64,
        position: i64,
        radar: String,
    }
}

table! {
    /// One bin of an estimate's whitened-residual histogram.
    ResidualBinRow in "estimate_residual_bins" {
        estimate_id: i64,
        bin: i64,
        components: i64,
    }
}

table! {
    /// A bias change a run detected.
    ChangeRow in "bias_changes" {
        run_id: i64,
        from_run: i64,
        radar: String,
        param: String,
        from_value: f64,
        to_value: f64,
        from_sigma: f64,
        to_sigma: f64,
        sigmas: f64,
        data_time: Option<f64>,
    }
}

table! {
    /// What testing a run's GPS/ADS-B references found.
    ReferenceIntegrityRow in "run_reference_integrity" {
        run_id: i64,
        tested_aircraft: i64,
        latency_s: Option<f64>,
        latency_sigma_s: Option<f64>,
        latency_removed_s: f64,
        withdrawn: bool,
    }
}

table! {
    /// A reference aircraft a run excluded, and why.
    ExcludedReferenceRow in "run_excluded_references" {
        run_id: i64,
        position: i64,
        target: String,
        reason: String,
        statistic: f64,
        threshold: f64,
        radars: i64,
        pairs: i64,
        indicator: Option<String>,
    }
}

impl RunRow {
    /// The row of a run about to be stored under `term` (none for a run not stored).
    pub(super) fn of(
        run: &RunInput<'_>,
        term: Option<&Term>,
        started_at: &str,
        finished_at: &str,
    ) -> RunRow {
        let split = run.split;
        RunRow {
            started_at: started_at.to_string(),
            finished_at: finished_at.to_string(),
            mode: run.solution.mode.as_str().to_string(),
            trigger_kind: run.trigger.as_str().to_string(),
            plots: run.plots as i64,
            reference_points: run.reference_points as i64,
            data_time: run.data_time,
            duration_ms: run
                .finished
                .duration_since(run.started)
                .unwrap_or_default()
                .as_secs_f64()
                * 1000.0,
            accepted: run
                .solution
                .estimates
                .iter()
                .filter(|e| e.status == Status::Accepted)
                .count() as i64,
            epoch: term.map(|t| t.epoch),
            instance: term.map(|t| t.instance.clone()),
            split_pairs: split.map(|q| q.pairs),
            split_raw_median_m: split.and_then(|q| q.raw_median_m),
            split_raw_p95_m: split.and_then(|q| q.raw_p95_m),
            split_corrected_median_m: split.and_then(|q| q.corrected_median_m),
            split_corrected_p95_m: split.and_then(|q| q.corrected_p95_m),
        }
    }

    /// The run's record (its reference screening is read from its own table).
    pub(super) fn into_record(self, run_id: i64) -> Result<RunRecord, StorageError> {
        Ok(RunRecord {
            run_id,
            mode: self.mode.parse().map_err(StorageError::Corrupt)?,
            trigger: Trigger::parse(&self.trigger_kind)?,
            started_at: self.started_at,
            finished_at: self.finished_at,
            plots: self.plots,
            reference_points: self.reference_points,
            data_time: self.data_time,
            duration_ms: self.duration_ms,
            accepted: self.accepted,
            split: self.split_pairs.map(|pairs| SplitFigures {
                pairs,
                raw_median_m: self.split_raw_median_m,
                raw_p95_m: self.split_raw_p95_m,
                corrected_median_m: self.split_corrected_median_m,
                corrected_p95_m: self.split_corrected_p95_m,
            }),
            references: None,
        })
    }
}

/// The rows of one estimate's child tables, once its own row has its id.
pub(super) struct EstimateChildren {
    pub(super) parameters: Vec<ParameterRow>,
    pub(super) covariance: Vec<CovarianceRow>,
    pub(super) neighbours: Vec<NeighbourRow>,
    pub(super) bins: Vec<ResidualBinRow>,
}

impl EstimateRow {
    pub(super) fn of(s: &StoredEstimate) -> EstimateRow {
        // A value exists only for a listed parameter, so 0 stands for none.
        let value = |v: &ParamValues, p: Param| v.get(p).unwrap_or(0.0);
        let e = &s.estimate;
        let a = e.association;
        let w = e.residuals.as_ref();
        let t = e.integrity.as_ref();
        let p = t.and_then(|t| t.protection.as_ref());
        EstimateRow {
            run_id: s.run_id,
            radar: e.radar.clone(),
            reference_radar: e.reference.clone(),
            status: e.status.as_str().to_string(),
            pairs: e.pairs as i64,
            rejected_pairs: e.rejected_pairs as i64,
            residual_rms_m: e.residual_rms_m,
            chi2_per_dof: e.chi2_per_dof,
            condition_number: e.condition,
            estimated_at: s.estimated_at.clone(),
            range_offset_m: value(&e.params, Param::RangeOffset),
            azimuth_offset_deg: value(&e.params, Param::AzimuthOffset),
            site_east_m: value(&e.params, Param::SiteEast),
            site_north_m: value(&e.params, Param::SiteNorth),
            range_gain: value(&e.params, Param::RangeGain),
            time_offset_s: value(&e.params, Param::TimeOffset),
            range_offset_sigma_m: value(&e.sigma, Param::RangeOffset),
            azimuth_offset_sigma_deg: value(&e.sigma, Param::AzimuthOffset),
            site_east_sigma_m: value(&e.sigma, Param::SiteEast),
            site_north_sigma_m: value(&e.sigma, Param::SiteNorth),
            range_gain_sigma: value(&e.sigma, Param::RangeGain),
            time_offset_sigma_s: value(&e.sigma, Param::TimeOffset),
            datum: e.datum.map(|d| d.as_str().to_string()),
            relative_to: e.relative_to.clone(),
            held_from_run: e.held_from_run,
            noise_range_sigma_m: e.noise.map(|n| n.range_sigma_m),
            noise_azimuth_sigma_deg: e.noise.map(|n| n.azimuth_sigma_deg),
            noise_range_sigma_se_m: e.noise_sigma.map(|n| n.range_sigma_m),
            noise_azimuth_sigma_se_deg: e.noise_sigma.map(|n| n.azimuth_sigma_deg),
            identity_pairs: a.map(|a| a.identity_pairs as i64),
            gated_pairs: a.map(|a| a.gated_pairs as i64),
            ambiguous_rejected: a.map(|a| a.ambiguous_rejected as i64),
            misassociation_rate: a.and_then(|a| a.misassociation_rate),
            residual_pairs: w.map(|w| w.pairs as i64),
            residual_beyond_gate: w.map(|w| w.beyond_gate as i64),
            residual_mean: w.map(|w| w.mean),
            residual_sd: w.map(|w| w.sd),
            residual_outside: w.map(|w| w.outside as i64),
            anchor: e.anchor.clone(),
            anchors: e.anchors as i64,
            chain_links: e.chain_links.map(|l| l as i64),
            clock_drift_s_per_h: t.and_then(|t| t.clock_drift_s_per_h),
            clock_drift_sigma_s_per_h: t.and_then(|t| t.clock_drift_sigma_s_per_h),
            gated_share: t.and_then(|t| t.gated_share),
            radar_excluded: t
                .and_then(|t| t.excluded)
                .map(|x| RadarExclusion::as_str(x).to_string()),
            tested_targets: t.and_then(|t| t.tested_targets).map(|n| n as i64),
            disputed_targets: t.and_then(|t| t.disputed_targets).map(|n| n as i64),
            protection_state: p.map(|p| p.state.as_str().to_string()),
            protection_level_m: p.and_then(|p| p.level_m),
            protection_sigma_m: p.map(|p| p.sigma_m),
            protection_range_m: p.map(|p| p.range_m),
            protection_hypotheses: p.map(|p| p.hypotheses as i64),
            protection_source: p.and_then(|p| p.source.clone()),
            separation_chi2: p.and_then(|p| p.separation_chi2),
            separation_limit: p.and_then(|p| p.separation_limit),
        }
    }

    /// The rows of `s`'s child tables, under `estimate_id`.
    pub(super) fn children(s: &StoredEstimate, estimate_id: i64) -> EstimateChildren {
        let e = &s.estimate;
        let listed = |names: &[&str]| -> Vec<(i64, String)> {
            names
                .iter()
                .enumerate()
                .map(|(position, name)| (position as i64, name.to_string()))
                .collect()
        };
        let neighbours: Vec<&str> = e.anchor_neighbours.iter().map(String::as_str).collect();
        EstimateChildren {
            parameters: listed(&e.parameters)
                .into_iter()
                .map(|(position, name)| ParameterRow {
                    estimate_id,
                    position,
                    name,
                })
                .collect(),
            covariance: e
                .covariance
                .iter()
                .enumerate()
                .flat_map(|(row, values)| {
                    values
                        .iter()
                        .enumerate()
                        .map(move |(col, value)| CovarianceRow {
                            estimate_id,
                            row_index: row as i64,
                            col_index: col as i64,
                            value: *value,
                        })
                })
                .collect(),
            neighbours: listed(&neighbours)
                .into_iter()
                .map(|(position, radar)| NeighbourRow {
                    estimate_id,
                    position,
                    radar,
                })
                .collect(),
            bins: e
                .residuals
                .iter()
                .flat_map(|w| w.histogram.iter().enumerate())
                .map(|(bin, n)| ResidualBinRow {
                    estimate_id,
                    bin: bin as i64,
                    components: *n as i64,
                })
                .collect(),
        }
    }

    /// The estimate this row holds, without what its child tables hold (parameter
    /// names, covariance, neighbours, histogram: filled in by the reader).
    pub(super) fn into_estimate(self) -> Result<StoredEstimate, StorageError> {
        let values = |v: [f64; 6]| ParamValues {
            range_offset_m: Some(v[0]),
            azimuth_offset_deg: Some(v[1]),
            site_east_m: Some(v[2]),
            site_north_m: Some(v[3]),
            range_gain: Some(v[4]),
            time_offset_s: Some(v[5]),
        };
        let noise = |range: Option<f64>, azimuth: Option<f64>| match (range, azimuth) {
            (Some(range_sigma_m), Some(azimuth_sigma_deg)) => Some(NoiseFigures {
                range_sigma_m,
                azimuth_sigma_deg,
            }),
            _ => None,
        };
        let params = values([
            self.range_offset_m,
            self.azimuth_offset_deg,
            self.site_east_m,
            self.site_north_m,
            self.range_gain,
            self.time_offset_s,
        ]);
        let sigma = values([
            self.range_offset_sigma_m,
            self.azimuth_offset_sigma_deg,
            self.site_east_sigma_m,
            self.site_north_sigma_m,
            self.range_gain_sigma,
            self.time_offset_sigma_s,
        ]);
        let association = match (
            self.identity_pairs,
            self.gated_pairs,
            self.ambiguous_rejected,
        ) {
            (Some(identity), Some(gated), Some(ambiguous)) => Some(AssociationFigures {
                identity_pairs: count(identity, "identity_pairs")?,
                gated_pairs: count(gated, "gated_pairs")?,
                ambiguous_rejected: count(ambiguous, "ambiguous_rejected")?,
                misassociation_rate: self.misassociation_rate,
            }),
            _ => None,
        };
        let residuals = match (
            self.residual_pairs,
            self.residual_beyond_gate,
            self.residual_outside,
            self.residual_mean,
            self.residual_sd,
        ) {
            (Some(pairs), Some(beyond_gate), Some(outside), Some(mean), Some(sd)) => {
                Some(ResidualSummary {
                    pairs: count(pairs, "residual_pairs")?,
                    beyond_gate: count(beyond_gate, "residual_beyond_gate")?,
                    mean,
                    sd,
                    histogram: vec![0; RESIDUAL_HISTOGRAM_BINS],
                    outside: count(outside, "residual_outside")?,
                })
            }
            _ => None,
        };
        let integrity = self.integrity()?;
        let estimate = RadarEstimate {
            radar: self.radar,
            reference: self.reference_radar,
            status: self.status.parse().map_err(StorageError::Corrupt)?,
            params,
            sigma,
            datum: self
                .datum
                .map(|d| d.parse::<Datum>().map_err(StorageError::Corrupt))
                .transpose()?,
            relative_to: self.relative_to,
            held_from_run: self.held_from_run,
            parameters: Vec::new(),
            correlation: Vec::new(),
            covariance: Vec::new(),
            pairs: count(self.pairs, "pairs")?,
            rejected_pairs: count(self.rejected_pairs, "rejected_pairs")?,
            residual_rms_m: self.residual_rms_m,
            chi2_per_dof: self.chi2_per_dof,
            condition: self.condition_number,
            noise: noise(self.noise_range_sigma_m, self.noise_azimuth_sigma_deg),
            noise_sigma: noise(self.noise_range_sigma_se_m, self.noise_azimuth_sigma_se_deg),
            association,
            residuals,
            anchor: self.anchor,
            anchors: count(self.anchors, "anchors")?,
            anchor_neighbours: Vec::new(),
            chain_links: self
                .chain_links
                .map(|l| count(l, "chain_links"))
                .transpose()?,
            integrity,
            bias: BiasVector::zeros(),
            bias_covariance: BiasCovariance::zeros(),
            solved_with: Vec::new(),
        };
        Ok(StoredEstimate {
            run_id: self.run_id,
            estimated_at: self.estimated_at,
            estimate,
        })
    }

    /// The radar's tests; `None` where none ran (an estimate not accepted before them).
    fn integrity(&self) -> Result<Option<RadarIntegrity>, StorageError> {
        let excluded = self
            .radar_excluded
            .as_deref()
            .map(|x| x.parse().map_err(StorageError::Corrupt))
            .transpose()?;
        let protection = match &self.protection_state {
            Some(state) => Some(ProtectionLevel {
                state: state.parse().map_err(StorageError::Corrupt)?,
                level_m: self.protection_level_m,
                sigma_m: self.protection_sigma_m.unwrap_or(f64::NAN),
                range_m: self.protection_range_m.unwrap_or(f64::NAN),
                hypotheses: count(
                    self.protection_hypotheses.unwrap_or(0),
                    "protection_hypotheses",
                )?,
                source: self.protection_source.clone(),
                separation_chi2: self.separation_chi2,
                separation_limit: self.separation_limit,
            }),
            None => None,
        };
        let t = RadarIntegrity {
            clock_drift_s_per_h: self.clock_drift_s_per_h,
            clock_drift_sigma_s_per_h: self.clock_drift_sigma_s_per_h,
            gated_share: self.gated_share,
            tested_targets: self
                .tested_targets
                .map(|n| count(n, "tested_targets"))
                .transpose()?,
            disputed_targets: self
                .disputed_targets
                .map(|n| count(n, "disputed_targets"))
                .transpose()?,
            excluded,
            protection,
        };
        Ok((t != RadarIntegrity::default()).then_some(t))
    }
}

impl ChangeRow {
    pub(super) fn of(c: &BiasChange) -> ChangeRow {
        ChangeRow {
            run_id: c.run_id,
            from_run: c.from_run,
            radar: c.radar.clone(),
            param: c.param.to_string(),
            from_value: c.from,
            to_value: c.to,
            from_sigma: c.from_sigma,
            to_sigma: c.to_sigma,
            sigmas: c.sigmas,
            data_time: c.data_time,
        }
    }

    pub(super) fn into_change(self) -> Result<BiasChange, StorageError> {
        let param = Param::named(&self.param)
            .ok_or_else(|| StorageError::Corrupt(format!("unknown parameter {:?}", self.param)))?;
        Ok(BiasChange {
            run_id: self.run_id,
            from_run: self.from_run,
            radar: self.radar,
            param: param.name(),
            from: self.from_value,
            to: self.to_value,
            from_sigma: self.from_sigma,
            to_sigma: self.to_sigma,
            sigmas: self.sigmas,
            data_time: self.data_time,
        })
    }
}

impl ReferenceIntegrityRow {
    pub(super) fn of(run_id: i64, r: &ReferenceIntegrity) -> ReferenceIntegrityRow {
        ReferenceIntegrityRow {
            run_id,
            tested_aircraft: r.tested_aircraft as i64,
            latency_s: r.latency_s,
            latency_sigma_s: r.latency_sigma_s,
            latency_removed_s: r.latency_removed_s,
            withdrawn: r.withdrawn,
        }
    }

    /// The screening, without its excluded aircraft (rows of their own).
    pub(super) fn into_integrity(self) -> Result<ReferenceIntegrity, StorageError> {
        Ok(ReferenceIntegrity {
            tested_aircraft: count(self.tested_aircraft, "tested_aircraft")?,
            latency_s: self.latency_s,
            latency_sigma_s: self.latency_sigma_s,
            latency_removed_s: self.latency_removed_s,
            excluded: Vec::new(),
            withdrawn: self.withdrawn,
        })
    }
}

impl ExcludedReferenceRow {
    pub(super) fn all(run_id: i64, r: &ReferenceIntegrity) -> Vec<ExcludedReferenceRow> {
        r.excluded
            .iter()
            .enumerate()
            .map(|(position, e)| ExcludedReferenceRow {
                run_id,
                position: position as i64,
                target: e.target.clone(),
                reason: e.reason.as_str().to_string(),
                statistic: e.statistic,
                threshold: e.threshold,
                radars: e.radars as i64,
                pairs: e.pairs as i64,
                indicator: e.indicator.map(|i| Indicator::as_str(i).to_string()),
            })
            .collect()
    }

    pub(super) fn into_excluded(self) -> Result<ExcludedReference, StorageError> {
        Ok(ExcludedReference {
            reason: self.reason.parse().map_err(StorageError::Corrupt)?,
            indicator: self
                .indicator
                .map(|i| i.parse())
                .transpose()
                .map_err(StorageError::Corrupt)?,
            target: self.target,
            statistic: self.statistic,
            threshold: self.threshold,
            radars: count(self.radars, "radars")?,
            pairs: count(self.pairs, "pairs")?,
        })
    }
}
