-- A radar's own tests (registration::integrity::radars): its clock's drift against the
-- GPS/ADS-B time, the targets it was cross-checked on and those disputed to it, the
-- share of its pairs the outlier gate removed, and the test that took it out of the
-- run, if any.
ALTER TABLE estimates ADD COLUMN clock_drift_s_per_h REAL;
ALTER TABLE estimates ADD COLUMN clock_drift_sigma_s_per_h REAL;
ALTER TABLE estimates ADD COLUMN gated_share REAL;
ALTER TABLE estimates ADD COLUMN radar_excluded TEXT
    CHECK (radar_excluded IN ('clock_drift', 'disputed', 'gated'));
ALTER TABLE estimates ADD COLUMN tested_targets INTEGER;
ALTER TABLE estimates ADD COLUMN disputed_targets INTEGER;
