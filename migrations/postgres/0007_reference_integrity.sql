-- As migrations/sqlite/0012: what testing a run's GPS/ADS-B references found.
CREATE TABLE run_reference_integrity (
    run_id            BIGINT PRIMARY KEY REFERENCES runs(id) ON DELETE CASCADE,
    tested_aircraft   BIGINT NOT NULL,
    latency_s         DOUBLE PRECISION,
    latency_sigma_s   DOUBLE PRECISION,
    latency_removed_s DOUBLE PRECISION NOT NULL,
    withdrawn         BOOLEAN NOT NULL
);

CREATE TABLE run_excluded_references (
    run_id    BIGINT NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    position  BIGINT NOT NULL,
    target    TEXT NOT NULL,
    reason    TEXT NOT NULL CHECK (reason IN ('offset', 'time')),
    statistic DOUBLE PRECISION NOT NULL,
    threshold DOUBLE PRECISION NOT NULL,
    radars    BIGINT NOT NULL,
    pairs     BIGINT NOT NULL,
    PRIMARY KEY (run_id, position)
);
