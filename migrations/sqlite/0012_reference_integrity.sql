-- What testing a run's GPS/ADS-B references against the radars found
-- (registration::integrity): one row a run, and the aircraft it excluded, in order.
CREATE TABLE run_reference_integrity (
    run_id            INTEGER PRIMARY KEY REFERENCES runs(id) ON DELETE CASCADE,
    tested_aircraft   INTEGER NOT NULL,
    latency_s         REAL,
    latency_sigma_s   REAL,
    latency_removed_s REAL NOT NULL,
    withdrawn         INTEGER NOT NULL CHECK (withdrawn IN (0, 1))
);

CREATE TABLE run_excluded_references (
    run_id    INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    position  INTEGER NOT NULL,
    target    TEXT NOT NULL,
    reason    TEXT NOT NULL CHECK (reason IN ('offset', 'time')),
    statistic REAL NOT NULL,
    threshold REAL NOT NULL,
    radars    INTEGER NOT NULL,
    pairs     INTEGER NOT NULL,
    PRIMARY KEY (run_id, position)
);
