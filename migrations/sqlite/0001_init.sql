-- Registration runs and every radar's result in each, accepted or not.
CREATE TABLE runs (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    started_at    TEXT    NOT NULL,
    finished_at   TEXT    NOT NULL,
    mode          TEXT    NOT NULL,
    trigger_kind  TEXT    NOT NULL,
    plots         INTEGER NOT NULL,
    reference_points INTEGER NOT NULL,
    data_time     REAL,
    duration_ms   REAL    NOT NULL,
    accepted      INTEGER NOT NULL
);

CREATE TABLE estimates (
    id              INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id          INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    radar           TEXT    NOT NULL,
    reference_radar TEXT,
    status          TEXT    NOT NULL,
    params          TEXT    NOT NULL,
    sigma           TEXT    NOT NULL,
    covariance      TEXT    NOT NULL,
    pairs           INTEGER NOT NULL,
    rejected_pairs  INTEGER NOT NULL,
    residual_rms_m  REAL,
    chi2_per_dof    REAL,
    condition_number REAL,
    estimated_at    TEXT    NOT NULL,
    -- The engine's JSON for this radar, as served.
    body            TEXT    NOT NULL
);

CREATE INDEX estimates_by_radar ON estimates (radar, id DESC);
CREATE INDEX estimates_accepted ON estimates (radar, status, id DESC);
