-- As migrations/sqlite/0016: `protection_alarm` is a reason a radar was taken out.
ALTER TABLE estimates DROP CONSTRAINT estimates_radar_excluded_check;
ALTER TABLE estimates ADD CONSTRAINT estimates_radar_excluded_check
    CHECK (radar_excluded IN ('clock_drift', 'disputed', 'gated', 'separation', 'protection_alarm'));
