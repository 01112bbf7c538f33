//! Storage round trips: typed rows, fencing, migrations.

use std::str::FromStr;

use sqlx::Row;
use sqlx::sqlite::{SqliteConnectOptions, SqlitePool};

use super::*;
use crate::domain::NoiseFigures;
use crate::domain::params::{BiasVector, Datum, Param, ParamValues, correlation};
use crate::registration::integrity::{ProtectionLevel, RadarIntegrity};
use crate::registration::{AssociationFigures, RESIDUAL_HISTOGRAM_BINS, ResidualSummary, Status};

/// An accepted, absolute estimate of radar B against A with every figure filled, for
/// the tests here and the outputs' (CAT063).
pub(crate) fn example_estimate() -> RadarEstimate {
    let mut e = RadarEstimate {
        radar: "B".into(),
        reference: Some("A".into()),
        status: Status::Accepted,
        params: ParamValues {
            range_offset_m: Some(120.5),
            azimuth_offset_deg: Some(-0.25),
            ..ParamValues::default()
        },
        sigma: ParamValues {
            range_offset_m: Some(3.0),
            azimuth_offset_deg: Some(0.01),
            ..ParamValues::default()
        },
        datum: Some(Datum::Absolute),
        relative_to: None,
        held_from_run: None,
        noise: Some(NoiseFigures {
            range_sigma_m: 48.5,
            azimuth_sigma_deg: 0.081,
        }),
        noise_sigma: Some(NoiseFigures {
            range_sigma_m: 1.1,
            azimuth_sigma_deg: 0.002,
        }),
        association: Some(AssociationFigures {
            identity_pairs: 600,
            gated_pairs: 400,
            ambiguous_rejected: 2,
            misassociation_rate: Some(0.001),
        }),
        anchor: Some("A".into()),
        anchors: 3,
        anchor_neighbours: vec!["D".into(), "E".into()],
        chain_links: Some(2),
        integrity: Some(RadarIntegrity {
            clock_drift_s_per_h: Some(0.12),
            clock_drift_sigma_s_per_h: Some(0.05),
            gated_share: Some(0.003),
            tested_targets: Some(12),
            disputed_targets: Some(0),
            excluded: None,
            protection: Some(ProtectionLevel {
                state: crate::registration::integrity::ProtectionState::Protected,
                level_m: Some(41.5),
                sigma_m: 6.25,
                range_m: 180e3,
                hypotheses: 14,
                source: Some("aircraft 4ca123".into()),
                separation_chi2: Some(7.5),
                separation_limit: Some(24.1),
            }),
        }),
        parameters: vec![Param::RangeOffset.name(), Param::AzimuthOffset.name()],
        correlation: Vec::new(),
        covariance: vec![vec![9.0, 0.015], vec![0.015, 1e-4]],
        pairs: 1000,
        rejected_pairs: 3,
        residual_rms_m: Some(50.0),
        chi2_per_dof: Some(1.02),
        condition: Some(12.0),
        residuals: Some(ResidualSummary {
            pairs: 3,
            beyond_gate: 1,
            mean: 0.125,
            sd: 0.875,
            histogram: (0..RESIDUAL_HISTOGRAM_BINS).collect(),
            outside: 2,
        }),
        bias: BiasVector::zeros(),
        bias_covariance: Default::default(),
        solved_with: Vec::new(),
    };
    e.correlation = correlation(&e.covariance);
    e
}

/// An estimate written and read back is the same, typed, with its covariance.
#[tokio::test]
async fn estimates_round_trip_as_typed_rows() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(
        &format!("sqlite://{}", dir.path().join("t.db").display()),
        "test",
    )
    .await
    .unwrap();
    let term = store.begin_term("test").await.unwrap();
    let e = example_estimate();
    let insufficient = RadarEstimate {
        radar: "B".into(),
        status: Status::InsufficientData,
        covariance: Vec::new(),
        correlation: Vec::new(),
        ..e.clone()
    };
    for est in [e, insufficient] {
        let solution = NetworkSolution {
            mode: Mode::Sequential,
            estimates: vec![est],
            warnings: Vec::new(),
            integrity: Default::default(),
        };
        let now = SystemTime::now();
        let StoredRun {
            record,
            estimates: stored,
            ..
        } = store
            .insert_run(
                &term,
                RunInput {
                    started: now,
                    finished: now,
                    trigger: Trigger::Manual,
                    plots: 10,
                    reference_points: 0,
                    data_time: Some(1.0),
                    split: Some(SplitFigures {
                        pairs: 12,
                        raw_median_m: Some(800.5),
                        raw_p95_m: Some(1200.0),
                        corrected_median_m: Some(55.25),
                        corrected_p95_m: None,
                    }),
                    solution: &solution,
                    changes: &[],
                },
            )
            .await
            .unwrap();
        let read = store.reader().history("B", 1).await.unwrap();
        assert_eq!(read, stored, "{record:?}");
    }
    let accepted = store.reader().latest_accepted("B").await.unwrap().unwrap();
    assert_eq!(accepted.estimate.status, Status::Accepted);
    assert!((accepted.estimate.correlation[0][1] - 0.5).abs() < 1e-12);
    let runs = store.reader().runs(10).await.unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0].trigger, Trigger::Manual);
    assert_eq!(runs[0].split.unwrap().corrected_median_m, Some(55.25));
    // A covariance cell lost: the estimate is corrupt, not read with a zero variance.
    let file = format!("sqlite://{}", dir.path().join("t.db").display());
    let pool = SqlitePool::connect(&file).await.unwrap();
    sqlx::query("DELETE FROM estimate_covariance WHERE row_index = 1 AND col_index = 1")
        .execute(&pool)
        .await
        .unwrap();
    match store.reader().history("B", 2).await {
        Err(StorageError::Corrupt(m)) => assert!(m.contains("(1, 1)"), "{m}"),
        other => panic!("a missing covariance cell read as {other:?}"),
    }
}

/// A second instance taking the next epoch on the same database fences the first:
/// its run is refused whole, nothing of it stored; the terms are kept in order.
#[tokio::test]
async fn a_later_term_fences_the_earlier_one() {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}", dir.path().join("t.db").display());
    let first = Store::open(&url, "a").await.unwrap();
    let old = first.begin_term("a").await.unwrap();
    let second = Store::open(&url, "b").await.unwrap();
    let new = second.begin_term("b").await.unwrap();
    assert_eq!((old.epoch, new.epoch), (1, 2));
    let solution = NetworkSolution {
        mode: Mode::Sequential,
        estimates: Vec::new(),
        warnings: Vec::new(),
        integrity: Default::default(),
    };
    macro_rules! input {
        () => {
            RunInput {
                started: SystemTime::now(),
                finished: SystemTime::now(),
                trigger: Trigger::Periodic,
                plots: 0,
                reference_points: 0,
                data_time: None,
                split: None,
                solution: &solution,
                changes: &[],
            }
        };
    }
    let refused = first.insert_run(&old, input!()).await;
    assert!(
        matches!(
            refused,
            Err(StorageError::Fenced { epoch: 1, current: Some(2), ref holder }) if holder.as_deref() == Some("b")
        ),
        "{:?}",
        refused.map(|r| r.record)
    );
    assert!(first.reader().runs(10).await.unwrap().is_empty());
    second.insert_run(&new, input!()).await.unwrap();
    let reader = first.reader();
    assert_eq!(reader.runs(10).await.unwrap().len(), 1);
    assert_eq!(reader.leader().await.unwrap(), Some(new.clone()));
    assert_eq!(reader.terms().await.unwrap(), vec![old, new]);
}

/// What older versions stored is relabelled by migration 0003: the fake "accepted
/// 0 ± 0" master becomes uncalibrated without values (and leaves the run's accepted
/// count), an unsolved estimate loses its values, a solved one gets its datum.
#[tokio::test]
async fn migration_0003_relabels_what_older_versions_stored() {
    let dir = tempfile::tempdir().unwrap();
    let old = dir.path().join("migrations");
    std::fs::create_dir(&old).unwrap();
    for f in ["0001_init.sql", "0002_typed_estimates.sql"] {
        std::fs::copy(format!("migrations/sqlite/{f}"), old.join(f)).unwrap();
    }
    let url = format!("sqlite://{}", dir.path().join("old.db").display());
    let options = SqliteConnectOptions::from_str(&url)
        .unwrap()
        .create_if_missing(true);
    let pool = SqlitePool::connect_with(options).await.unwrap();
    sqlx::migrate::Migrator::new(old.as_path())
        .await
        .unwrap()
        .run(&pool)
        .await
        .unwrap();
    sqlx::query(
        "INSERT INTO runs (started_at, finished_at, mode, trigger_kind, plots, reference_points, duration_ms, accepted)
         VALUES ('t', 't', 'sequential', 'manual', 100, 0, 1.0, 2)",
    )
    .execute(&pool)
    .await
    .unwrap();
    for (radar, reference, status, pairs) in [
        ("A", None, "accepted", 0),
        ("B", Some("A"), "accepted", 500),
        ("C", Some("A"), "insufficient_data", 3),
    ] {
        let id: i64 = sqlx::query(
            "INSERT INTO estimates (run_id, radar, reference_radar, status, pairs, rejected_pairs, estimated_at, range_offset_m)
             VALUES (1, ?, ?, ?, ?, 0, 't', 12.5) RETURNING id",
        )
        .bind(radar)
        .bind(reference)
        .bind(status)
        .bind(pairs)
        .fetch_one(&pool)
        .await
        .unwrap()
        .get(0);
        sqlx::query("INSERT INTO estimate_parameters VALUES (?, 0, 'range_offset_m')")
            .bind(id)
            .execute(&pool)
            .await
            .unwrap();
    }
    pool.close().await;

    let store = Store::open(&url, "test").await.unwrap();
    let reader = store.reader();
    let a = reader.history("A", 1).await.unwrap().remove(0);
    assert_eq!(a.estimate.status, Status::Uncalibrated);
    assert_eq!(
        (a.estimate.datum, a.estimate.params),
        (None, ParamValues::default())
    );
    assert!(a.estimate.parameters.is_empty());
    let b = reader.history("B", 1).await.unwrap().remove(0);
    assert_eq!(b.estimate.status, Status::Accepted);
    assert_eq!(b.estimate.datum, Some(Datum::Relative));
    assert_eq!(b.estimate.relative_to.as_deref(), Some("A"));
    assert_eq!(b.estimate.params.range_offset_m, Some(12.5));
    let c = reader.history("C", 1).await.unwrap().remove(0);
    assert_eq!(
        (c.estimate.datum, c.estimate.params.range_offset_m),
        (None, None)
    );
    assert_eq!(reader.runs(1).await.unwrap()[0].accepted, 1);
    assert!(store.reader().latest_accepted("A").await.unwrap().is_none());
}
