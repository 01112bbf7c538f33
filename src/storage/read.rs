//! The read-only handle's queries: runs, a radar's estimates and history, bias changes;
//! each estimate assembled from its row and its child tables' rows.

use std::collections::BTreeMap;

use sqlx::{FromRow, Row};

use super::rows::{
    ChangeRow, CovarianceRow, EstimateRow, ExcludedReferenceRow, NeighbourRow, ParameterRow,
    ReferenceIntegrityRow, ResidualBinRow, RunRow, count, statement,
};
use super::{Pool, Reader, RunRecord, StorageError, StoredEstimate, StoredRun};
use crate::domain::params::{Param, correlation};
use crate::registration::changes::BiasChange;
use crate::registration::integrity::ReferenceIntegrity;

/// Which estimates of a radar or run to read.
#[derive(Clone, Copy)]
enum Selection<'a> {
    /// A radar's newest `limit`, accepted ones only when `accepted`.
    Radar {
        radar: &'a str,
        accepted: bool,
        limit: i64,
    },
    /// Every estimate of one run, in the run's (configuration) order.
    Run(i64),
}

impl Selection<'_> {
    /// The estimates' filter and order, and the same filter on `e` for a child table
    /// joined to its estimate (both with the radar or run as `$1`).
    fn filters(self) -> (&'static str, &'static str) {
        match self {
            Selection::Radar {
                accepted: false, ..
            } => ("WHERE radar = $1 ORDER BY id DESC LIMIT $2", "e.radar = $1"),
            Selection::Radar { accepted: true, .. } => (
                "WHERE radar = $1 AND status = 'accepted' ORDER BY id DESC LIMIT $2",
                "e.radar = $1",
            ),
            Selection::Run(_) => ("WHERE run_id = $1 ORDER BY id", "e.run_id = $1"),
        }
    }
}

/// Binds a selection's radar or run (the `$1` of its child-table filter).
macro_rules! bind_selection {
    ($query:expr, $which:expr) => {
        match $which {
            Selection::Radar { radar, .. } => $query.bind(radar),
            Selection::Run(run_id) => $query.bind(run_id),
        }
    };
}

/// The `SELECT` of a child table's rows (alias `c`) whose estimates `child_filter`
/// selects, with ids in `$2..=$3`, in `order`.
fn child_sql(table: &str, columns: &str, child_filter: &str, order: &str) -> String {
    format!(
        "SELECT {columns} FROM {table} c JOIN estimates e ON e.id = c.estimate_id
         WHERE {child_filter} AND c.estimate_id BETWEEN $2 AND $3 {order}"
    )
}

/// An estimate's child tables' rows.
#[derive(Default)]
struct Children {
    names: Vec<ParameterRow>,
    cells: Vec<CovarianceRow>,
    neighbours: Vec<NeighbourRow>,
    bins: Vec<ResidualBinRow>,
}

impl Children {
    /// Completes `e` (read from estimate `id`'s row) with what its child rows hold.
    fn fill(self, id: i64, stored: &mut StoredEstimate) -> Result<(), StorageError> {
        let e = &mut stored.estimate;
        if let Some(w) = &mut e.residuals {
            for b in self.bins {
                let Some(slot) = usize::try_from(b.bin)
                    .ok()
                    .and_then(|bin| w.histogram.get_mut(bin))
                else {
                    return Err(StorageError::Corrupt(format!(
                        "residual bin {} of estimate {id}",
                        b.bin
                    )));
                };
                *slot = count(b.components, "components")?;
            }
        }
        e.parameters = self
            .names
            .into_iter()
            .map(|p| {
                Param::named(&p.name).map(Param::name).ok_or_else(|| {
                    StorageError::Corrupt(format!("parameter {:?} of estimate {id}", p.name))
                })
            })
            .collect::<Result<_, _>>()?;
        e.anchor_neighbours = self.neighbours.into_iter().map(|n| n.radar).collect();
        e.params = e.params.only(&e.parameters);
        e.sigma = e.sigma.only(&e.parameters);
        // An estimate that estimated nothing has no covariance cells.
        if self.cells.is_empty() {
            e.internal_from_edge();
            return Ok(());
        }
        // Otherwise every cell of the n×n matrix, once: a missing one would read as a
        // zero variance, a certainty the estimate never had.
        let n = e.parameters.len();
        let mut covariance = vec![vec![0.0; n]; n];
        let mut filled = vec![false; n * n];
        for c in self.cells {
            let (row, col) = (c.row_index, c.col_index);
            let Some(cell) = usize::try_from(row)
                .ok()
                .zip(usize::try_from(col).ok())
                .filter(|&(r, c)| r < n && c < n && !filled[r * n + c])
            else {
                return Err(StorageError::Corrupt(format!(
                    "covariance cell ({row}, {col}) of estimate {id} with {n} parameters: outside or twice"
                )));
            };
            filled[cell.0 * n + cell.1] = true;
            covariance[cell.0][cell.1] = c.value;
        }
        if let Some(missing) = filled.iter().position(|f| !f) {
            return Err(StorageError::Corrupt(format!(
                "covariance cell ({}, {}) of estimate {id} with {n} parameters is missing",
                missing / n,
                missing % n
            )));
        }
        e.correlation = correlation(&covariance);
        e.covariance = covariance;
        e.internal_from_edge();
        Ok(())
    }
}

impl Reader {
    /// The newest stored run's id.
    pub(crate) async fn latest_run_id(&self) -> Result<Option<i64>, StorageError> {
        Ok(on_pool!(&self.pool, p => {
            sqlx::query_scalar("SELECT MAX(id) FROM runs").fetch_one(p).await?
        }))
    }

    /// Detected bias changes, newest first; of one radar when given.
    pub async fn bias_changes(
        &self,
        radar: Option<&str>,
        limit: i64,
    ) -> Result<Vec<BiasChange>, StorageError> {
        let sql = format!(
            "SELECT {} FROM {} WHERE $1 IS NULL OR radar = $1 ORDER BY id DESC LIMIT $2",
            ChangeRow::columns(None),
            ChangeRow::TABLE
        );
        let rows: Vec<ChangeRow> = on_pool!(&self.pool, p => {
            sqlx::query_as(statement(&sql)).bind(radar).bind(limit).fetch_all(p).await?
        });
        rows.into_iter().map(ChangeRow::into_change).collect()
    }

    /// A radar's results, newest first.
    pub async fn history(
        &self,
        radar: &str,
        limit: i64,
    ) -> Result<Vec<StoredEstimate>, StorageError> {
        self.estimates(Selection::Radar {
            radar,
            accepted: false,
            limit,
        })
        .await
    }

    /// The newest accepted estimate of a radar.
    pub async fn latest_accepted(
        &self,
        radar: &str,
    ) -> Result<Option<StoredEstimate>, StorageError> {
        let mut found = self
            .estimates(Selection::Radar {
                radar,
                accepted: true,
                limit: 1,
            })
            .await?;
        Ok(found.pop())
    }

    /// One stored run: its record and every radar's estimate in it.
    pub async fn run(&self, run_id: i64) -> Result<Option<StoredRun>, StorageError> {
        let Some(record) = self.runs_where("WHERE id = $1", run_id).await?.pop() else {
            return Ok(None);
        };
        let estimates = self.estimates(Selection::Run(run_id)).await?;
        let sql = format!(
            "SELECT {} FROM {} WHERE run_id = $1 ORDER BY id",
            ChangeRow::columns(None),
            ChangeRow::TABLE
        );
        let rows: Vec<ChangeRow> = on_pool!(&self.pool, p => {
            sqlx::query_as(statement(&sql)).bind(run_id).fetch_all(p).await?
        });
        Ok(Some(StoredRun {
            record,
            estimates,
            changes: rows
                .into_iter()
                .map(ChangeRow::into_change)
                .collect::<Result<_, _>>()?,
        }))
    }

    /// Estimates selected by `which`, with their parameters and covariance.
    async fn estimates(&self, which: Selection<'_>) -> Result<Vec<StoredEstimate>, StorageError> {
        let (filter, child_filter) = which.filters();
        let sql = format!(
            "SELECT id, {} FROM {} {filter}",
            EstimateRow::columns(None),
            EstimateRow::TABLE
        );
        let by_position = "ORDER BY c.estimate_id, c.position";
        let names_sql = child_sql(
            ParameterRow::TABLE,
            &ParameterRow::columns(Some("c")),
            child_filter,
            by_position,
        );
        let cells_sql = child_sql(
            CovarianceRow::TABLE,
            &CovarianceRow::columns(Some("c")),
            child_filter,
            "",
        );
        let neighbours_sql = child_sql(
            NeighbourRow::TABLE,
            &NeighbourRow::columns(Some("c")),
            child_filter,
            by_position,
        );
        let bins_sql = child_sql(
            ResidualBinRow::TABLE,
            &ResidualBinRow::columns(Some("c")),
            child_filter,
            "",
        );
        let mut rows: Vec<(i64, EstimateRow)> = Vec::new();
        let mut children: BTreeMap<i64, Children> = BTreeMap::new();
        on_pool!(&self.pool, p => {
            let query = match which {
                Selection::Radar { radar, limit, .. } => sqlx::query(statement(&sql)).bind(radar).bind(limit),
                Selection::Run(run_id) => sqlx::query(statement(&sql)).bind(run_id),
            };
            for r in query.fetch_all(p).await? {
                rows.push((r.try_get("id")?, EstimateRow::from_row(&r)?));
            }
            let (Some(lo), Some(hi)) = (
                rows.iter().map(|e| e.0).min(),
                rows.iter().map(|e| e.0).max(),
            ) else {
                return Ok(Vec::new());
            };
            let names: Vec<ParameterRow> = bind_selection!(sqlx::query_as(statement(&names_sql)), which).bind(lo).bind(hi).fetch_all(p).await?;
            for r in names {
                children.entry(r.estimate_id).or_default().names.push(r);
            }
            let cells: Vec<CovarianceRow> = bind_selection!(sqlx::query_as(statement(&cells_sql)), which).bind(lo).bind(hi).fetch_all(p).await?;
            for r in cells {
                children.entry(r.estimate_id).or_default().cells.push(r);
            }
            let neighbours: Vec<NeighbourRow> = bind_selection!(sqlx::query_as(statement(&neighbours_sql)), which).bind(lo).bind(hi).fetch_all(p).await?;
            for r in neighbours {
                children.entry(r.estimate_id).or_default().neighbours.push(r);
            }
            let bins: Vec<ResidualBinRow> = bind_selection!(sqlx::query_as(statement(&bins_sql)), which).bind(lo).bind(hi).fetch_all(p).await?;
            for r in bins {
                children.entry(r.estimate_id).or_default().bins.push(r);
            }
        });
        let mut estimates = Vec::with_capacity(rows.len());
        for (id, row) in rows {
            let mut e = row.into_estimate()?;
            children.remove(&id).unwrap_or_default().fill(id, &mut e)?;
            estimates.push(e);
        }
        Ok(estimates)
    }

    /// Runs, newest first.
    pub async fn runs(&self, limit: i64) -> Result<Vec<RunRecord>, StorageError> {
        self.runs_where("ORDER BY id DESC LIMIT $1", limit).await
    }

    async fn runs_where(&self, filter: &str, value: i64) -> Result<Vec<RunRecord>, StorageError> {
        let sql = format!(
            "SELECT id, {} FROM {} {filter}",
            RunRow::columns(None),
            RunRow::TABLE
        );
        let mut runs = Vec::new();
        on_pool!(&self.pool, p => {
            for r in sqlx::query(statement(&sql)).bind(value).fetch_all(p).await? {
                runs.push(RunRow::from_row(&r)?.into_record(r.try_get("id")?)?);
            }
        });
        let mut integrity = self.reference_integrity(&runs).await?;
        for run in &mut runs {
            run.references = integrity.remove(&run.run_id);
        }
        Ok(runs)
    }

    /// The reference screening of `runs` that recorded one, by run id.
    async fn reference_integrity(
        &self,
        runs: &[RunRecord],
    ) -> Result<BTreeMap<i64, ReferenceIntegrity>, StorageError> {
        let mut by_run = BTreeMap::new();
        let (Some(lo), Some(hi)) = (
            runs.iter().map(|r| r.run_id).min(),
            runs.iter().map(|r| r.run_id).max(),
        ) else {
            return Ok(by_run);
        };
        let screening_sql = format!(
            "SELECT {} FROM {} WHERE run_id BETWEEN $1 AND $2",
            ReferenceIntegrityRow::columns(None),
            ReferenceIntegrityRow::TABLE
        );
        let excluded_sql = format!(
            "SELECT {} FROM {} WHERE run_id BETWEEN $1 AND $2 ORDER BY run_id, position",
            ExcludedReferenceRow::columns(None),
            ExcludedReferenceRow::TABLE
        );
        let (rows, excluded): (Vec<ReferenceIntegrityRow>, Vec<ExcludedReferenceRow>) = on_pool!(&self.pool, p => {
            let rows = sqlx::query_as(statement(&screening_sql)).bind(lo).bind(hi).fetch_all(p).await?;
            let excluded = sqlx::query_as(statement(&excluded_sql)).bind(lo).bind(hi).fetch_all(p).await?;
            (rows, excluded)
        });
        for r in rows {
            by_run.insert(r.run_id, r.into_integrity()?);
        }
        for e in excluded {
            let Some(integrity) = by_run.get_mut(&e.run_id) else {
                return Err(StorageError::Corrupt(format!(
                    "excluded reference {:?} of run {} without its screening",
                    e.target, e.run_id
                )));
            };
            integrity.excluded.push(e.into_excluded()?);
        }
        Ok(by_run)
    }
}
