-- As migrations/sqlite/0009: each estimate's whitened residuals, summarised.
ALTER TABLE estimates ADD COLUMN residual_pairs BIGINT;
ALTER TABLE estimates ADD COLUMN residual_beyond_gate BIGINT;
ALTER TABLE estimates ADD COLUMN residual_mean DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN residual_sd DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN residual_outside BIGINT;
CREATE TABLE estimate_residual_bins (
    estimate_id BIGINT NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    bin         BIGINT NOT NULL,
    components  BIGINT NOT NULL,
    PRIMARY KEY (estimate_id, bin)
);
