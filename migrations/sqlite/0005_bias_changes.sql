-- Detected bias changes: a radar's accepted estimate of one parameter beyond the
-- configured number of combined sigmas from its baseline (the estimate of run from_run).
CREATE TABLE bias_changes (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    from_run INTEGER NOT NULL,
    radar TEXT NOT NULL,
    param TEXT NOT NULL,
    from_value REAL NOT NULL,
    to_value REAL NOT NULL,
    from_sigma REAL NOT NULL,
    to_sigma REAL NOT NULL,
    sigmas REAL NOT NULL,
    data_time REAL
);
CREATE INDEX bias_changes_by_radar ON bias_changes (radar, id);
