-- A radar may be taken out because its own estimate's solution separation test raised
-- the alarm while the source it named passed its own tests
-- (registration::integrity::radars, `protection_alarm`): the CHECK on radar_excluded
-- gains the value. SQLite cannot alter a CHECK, so the column is rebuilt (values kept).
ALTER TABLE estimates ADD COLUMN radar_excluded_v3 TEXT
    CHECK (radar_excluded_v3 IN ('clock_drift', 'disputed', 'gated', 'separation', 'protection_alarm'));
UPDATE estimates SET radar_excluded_v3 = radar_excluded;
ALTER TABLE estimates DROP COLUMN radar_excluded;
ALTER TABLE estimates RENAME COLUMN radar_excluded_v3 TO radar_excluded;
