-- Estimates as typed rows: every parameter and sigma a number, the estimated
-- parameters and their covariance in rows of their own. Existing rows are carried over
-- from the JSON text they were stored as, which is then dropped.
ALTER TABLE estimates ADD COLUMN range_offset_m REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN azimuth_offset_deg REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN site_east_m REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN site_north_m REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN range_gain REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN time_offset_s REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN range_offset_sigma_m REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN azimuth_offset_sigma_deg REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN site_east_sigma_m REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN site_north_sigma_m REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN range_gain_sigma REAL NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN time_offset_sigma_s REAL NOT NULL DEFAULT 0;

UPDATE estimates SET
    range_offset_m = COALESCE(json_extract(params, '$.range_offset_m'), 0),
    azimuth_offset_deg = COALESCE(json_extract(params, '$.azimuth_offset_deg'), 0),
    site_east_m = COALESCE(json_extract(params, '$.site_east_m'), 0),
    site_north_m = COALESCE(json_extract(params, '$.site_north_m'), 0),
    range_gain = COALESCE(json_extract(params, '$.range_gain'), 0),
    time_offset_s = COALESCE(json_extract(params, '$.time_offset_s'), 0),
    range_offset_sigma_m = COALESCE(json_extract(sigma, '$.range_offset_m'), 0),
    azimuth_offset_sigma_deg = COALESCE(json_extract(sigma, '$.azimuth_offset_deg'), 0),
    site_east_sigma_m = COALESCE(json_extract(sigma, '$.site_east_m'), 0),
    site_north_sigma_m = COALESCE(json_extract(sigma, '$.site_north_m'), 0),
    range_gain_sigma = COALESCE(json_extract(sigma, '$.range_gain'), 0),
    time_offset_sigma_s = COALESCE(json_extract(sigma, '$.time_offset_s'), 0);

-- The estimated parameters, in the order of the covariance's rows and columns.
CREATE TABLE estimate_parameters (
    estimate_id INTEGER NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    position    INTEGER NOT NULL,
    name        TEXT    NOT NULL,
    PRIMARY KEY (estimate_id, position)
);
INSERT INTO estimate_parameters (estimate_id, position, name)
    SELECT e.id, p.key, p.value FROM estimates e, json_each(e.body, '$.parameters') p;

-- Absolute covariance of the estimated parameters, edge units (degrees for azimuth).
CREATE TABLE estimate_covariance (
    estimate_id INTEGER NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    row_index   INTEGER NOT NULL,
    col_index   INTEGER NOT NULL,
    value       REAL    NOT NULL,
    PRIMARY KEY (estimate_id, row_index, col_index)
);
INSERT INTO estimate_covariance (estimate_id, row_index, col_index, value)
    SELECT e.id, r.key, c.key, c.value
    FROM estimates e, json_each(e.covariance) r, json_each(r.value) c;

ALTER TABLE estimates DROP COLUMN params;
ALTER TABLE estimates DROP COLUMN sigma;
ALTER TABLE estimates DROP COLUMN covariance;
ALTER TABLE estimates DROP COLUMN body;
