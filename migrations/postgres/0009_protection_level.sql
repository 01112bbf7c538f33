-- As migrations/sqlite/0014: an accepted estimate's protection level and the
-- separation test behind it.
ALTER TABLE estimates ADD COLUMN protection_state TEXT
    CHECK (protection_state IN ('protected', 'alarm', 'unmonitored'));
ALTER TABLE estimates ADD COLUMN protection_level_m DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN protection_sigma_m DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN protection_range_m DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN protection_hypotheses BIGINT;
ALTER TABLE estimates ADD COLUMN protection_source TEXT;
ALTER TABLE estimates ADD COLUMN separation_chi2 DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN separation_limit DOUBLE PRECISION;
