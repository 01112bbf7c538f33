-- An accepted estimate's protection level (registration::integrity::protection): its
-- state, the bound on its corrected plots' error at the edge of its coverage with the
-- fault-free sigma there, the single-fault hypotheses tested, the source that sets the
-- level (or raised the alarm, or is unmonitored) and the closest separation test.
ALTER TABLE estimates ADD COLUMN protection_state TEXT
    CHECK (protection_state IN ('protected', 'alarm', 'unmonitored'));
ALTER TABLE estimates ADD COLUMN protection_level_m REAL;
ALTER TABLE estimates ADD COLUMN protection_sigma_m REAL;
ALTER TABLE estimates ADD COLUMN protection_range_m REAL;
ALTER TABLE estimates ADD COLUMN protection_hypotheses INTEGER;
ALTER TABLE estimates ADD COLUMN protection_source TEXT;
ALTER TABLE estimates ADD COLUMN separation_chi2 REAL;
ALTER TABLE estimates ADD COLUMN separation_limit REAL;
