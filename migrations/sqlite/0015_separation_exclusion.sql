-- A radar may be taken out because other radars' solution separation tests named it
-- (registration::integrity::radars, `separation`): the CHECK on radar_excluded gains
-- the value. SQLite cannot alter a CHECK, so the column is rebuilt (its values kept).
ALTER TABLE estimates ADD COLUMN radar_excluded_v2 TEXT
    CHECK (radar_excluded_v2 IN ('clock_drift', 'disputed', 'gated', 'separation'));
UPDATE estimates SET radar_excluded_v2 = radar_excluded;
ALTER TABLE estimates DROP COLUMN radar_excluded;
ALTER TABLE estimates RENAME COLUMN radar_excluded_v2 TO radar_excluded;
