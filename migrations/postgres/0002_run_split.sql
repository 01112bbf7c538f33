-- As migrations/sqlite/0008: the split distance at each run.
ALTER TABLE runs ADD COLUMN split_pairs BIGINT;
ALTER TABLE runs ADD COLUMN split_raw_median_m DOUBLE PRECISION;
ALTER TABLE runs ADD COLUMN split_raw_p95_m DOUBLE PRECISION;
ALTER TABLE runs ADD COLUMN split_corrected_median_m DOUBLE PRECISION;
ALTER TABLE runs ADD COLUMN split_corrected_p95_m DOUBLE PRECISION;
