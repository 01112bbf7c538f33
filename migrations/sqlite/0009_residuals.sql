-- What each estimate's datum rests on (continental networks: every radar may be anchored
-- on GPS/ADS-B), and each estimate's whitened residuals against its link, summarised (a report draws them
-- from the database, which keeps no plots): counts, mean, sd, and a histogram by bin.
ALTER TABLE estimates ADD COLUMN residual_pairs INTEGER;
ALTER TABLE estimates ADD COLUMN residual_beyond_gate INTEGER;
ALTER TABLE estimates ADD COLUMN residual_mean REAL;
ALTER TABLE estimates ADD COLUMN residual_sd REAL;
ALTER TABLE estimates ADD COLUMN residual_outside INTEGER;
ALTER TABLE estimates ADD COLUMN anchor TEXT;
ALTER TABLE estimates ADD COLUMN anchors INTEGER NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN chain_links INTEGER;
CREATE TABLE estimate_residual_bins (
    estimate_id INTEGER NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    bin         INTEGER NOT NULL,
    components  INTEGER NOT NULL,
    PRIMARY KEY (estimate_id, bin)
);
