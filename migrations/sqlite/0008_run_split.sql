-- The split distance at each run: over the last two minutes of data, between radars'
-- time-aligned positions of the same target, raw and with the run's corrections.
ALTER TABLE runs ADD COLUMN split_pairs INTEGER;
ALTER TABLE runs ADD COLUMN split_raw_median_m REAL;
ALTER TABLE runs ADD COLUMN split_raw_p95_m REAL;
ALTER TABLE runs ADD COLUMN split_corrected_median_m REAL;
ALTER TABLE runs ADD COLUMN split_corrected_p95_m REAL;
