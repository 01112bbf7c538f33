-- Each radar's noise estimated from the run's residuals, with standard errors; NULL
-- without enough pairs (and for every run stored before noise was estimated).
ALTER TABLE estimates ADD COLUMN noise_range_sigma_m REAL;
ALTER TABLE estimates ADD COLUMN noise_azimuth_sigma_deg REAL;
ALTER TABLE estimates ADD COLUMN noise_range_sigma_se_m REAL;
ALTER TABLE estimates ADD COLUMN noise_azimuth_sigma_se_deg REAL;
