-- As migrations/sqlite/0009: what each estimate's datum rests on, and its whitened
-- residuals, summarised.
ALTER TABLE estimates ADD COLUMN residual_pairs BIGINT;
ALTER TABLE estimates ADD COLUMN residual_beyond_gate BIGINT;
ALTER TABLE estimates ADD COLUMN residual_mean DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN residual_sd DOUBLE PRECISION;
ALTER TABLE estimates ADD COLUMN residual_outside BIGINT;
ALTER TABLE estimates ADD COLUMN anchor TEXT;
ALTER TABLE estimates ADD COLUMN anchors BIGINT NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN chain_links BIGINT;
CREATE TABLE estimate_residual_bins (
    estimate_id BIGINT NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    bin         BIGINT NOT NULL,
    components  BIGINT NOT NULL,
    PRIMARY KEY (estimate_id, bin)
);
