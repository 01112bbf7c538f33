-- The schema of migrations/sqlite (0001-0007) as it stands after all of them, for
-- PostgreSQL: the same tables and columns, so that the same queries serve both.
CREATE TABLE runs (
    id               BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    started_at       TEXT             NOT NULL,
    finished_at      TEXT             NOT NULL,
    mode             TEXT             NOT NULL,
    trigger_kind     TEXT             NOT NULL,
    plots            BIGINT           NOT NULL,
    reference_points BIGINT           NOT NULL,
    data_time        DOUBLE PRECISION,
    duration_ms      DOUBLE PRECISION NOT NULL,
    accepted         BIGINT           NOT NULL,
    epoch            BIGINT,
    instance         TEXT
);

CREATE TABLE estimates (
    id                         BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    run_id                     BIGINT           NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    radar                      TEXT             NOT NULL,
    reference_radar            TEXT,
    status                     TEXT             NOT NULL,
    pairs                      BIGINT           NOT NULL,
    rejected_pairs             BIGINT           NOT NULL,
    residual_rms_m             DOUBLE PRECISION,
    chi2_per_dof               DOUBLE PRECISION,
    condition_number           DOUBLE PRECISION,
    estimated_at               TEXT             NOT NULL,
    range_offset_m             DOUBLE PRECISION NOT NULL DEFAULT 0,
    azimuth_offset_deg         DOUBLE PRECISION NOT NULL DEFAULT 0,
    site_east_m                DOUBLE PRECISION NOT NULL DEFAULT 0,
    site_north_m               DOUBLE PRECISION NOT NULL DEFAULT 0,
    range_gain                 DOUBLE PRECISION NOT NULL DEFAULT 0,
    time_offset_s              DOUBLE PRECISION NOT NULL DEFAULT 0,
    range_offset_sigma_m       DOUBLE PRECISION NOT NULL DEFAULT 0,
    azimuth_offset_sigma_deg   DOUBLE PRECISION NOT NULL DEFAULT 0,
    site_east_sigma_m          DOUBLE PRECISION NOT NULL DEFAULT 0,
    site_north_sigma_m         DOUBLE PRECISION NOT NULL DEFAULT 0,
    range_gain_sigma           DOUBLE PRECISION NOT NULL DEFAULT 0,
    time_offset_sigma_s        DOUBLE PRECISION NOT NULL DEFAULT 0,
    datum                      TEXT,
    relative_to                TEXT,
    held_from_run              BIGINT,
    noise_range_sigma_m        DOUBLE PRECISION,
    noise_azimuth_sigma_deg    DOUBLE PRECISION,
    noise_range_sigma_se_m     DOUBLE PRECISION,
    noise_azimuth_sigma_se_deg DOUBLE PRECISION,
    identity_pairs             BIGINT,
    gated_pairs                BIGINT,
    ambiguous_rejected         BIGINT,
    misassociation_rate        DOUBLE PRECISION
);
CREATE INDEX estimates_by_radar ON estimates (radar, id DESC);
CREATE INDEX estimates_accepted ON estimates (radar, status, id DESC);
CREATE INDEX estimates_by_run ON estimates (run_id);

CREATE TABLE estimate_parameters (
    estimate_id BIGINT NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    position    BIGINT NOT NULL,
    name        TEXT   NOT NULL,
    PRIMARY KEY (estimate_id, position)
);

CREATE TABLE estimate_covariance (
    estimate_id BIGINT           NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    row_index   BIGINT           NOT NULL,
    col_index   BIGINT           NOT NULL,
    value       DOUBLE PRECISION NOT NULL,
    PRIMARY KEY (estimate_id, row_index, col_index)
);

CREATE TABLE bias_changes (
    id         BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    run_id     BIGINT           NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    from_run   BIGINT           NOT NULL,
    radar      TEXT             NOT NULL,
    param      TEXT             NOT NULL,
    from_value DOUBLE PRECISION NOT NULL,
    to_value   DOUBLE PRECISION NOT NULL,
    from_sigma DOUBLE PRECISION NOT NULL,
    to_sigma   DOUBLE PRECISION NOT NULL,
    sigmas     DOUBLE PRECISION NOT NULL,
    data_time  DOUBLE PRECISION
);
CREATE INDEX bias_changes_by_radar ON bias_changes (radar, id);

CREATE TABLE cluster_leader (
    id       BIGINT PRIMARY KEY CHECK (id = 1),
    epoch    BIGINT NOT NULL,
    instance TEXT   NOT NULL
);
CREATE TABLE leader_epochs (
    epoch    BIGINT PRIMARY KEY,
    instance TEXT   NOT NULL,
    taken_at TEXT   NOT NULL
);
