-- As migrations/sqlite/0013: a radar's own tests (clock drift, disputed targets, gated share) and the
-- test that took it out of the run, if any.
ALTER TABLE estimates ADD COLUMN clock_drift_s_per_h DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN clock_drift_sigma_s_per_h DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN gated_share DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN radar_excluded TEXT
    CHECK (radar_excluded IN ('clock_drift', 'disputed', 'gated'));
ALTER TABLE estimates ADD COLUMN tested_targets BIGINT;
ALTER TABLE estimates ADD COLUMN disputed_targets BIGINT;
