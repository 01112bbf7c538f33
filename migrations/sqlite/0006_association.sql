-- How each estimate's pairs were found: by address or by association, the tracklets
-- left unpaired as ambiguous, and the estimated mis-association rate. NULL without pairs.
ALTER TABLE estimates ADD COLUMN identity_pairs INTEGER;
ALTER TABLE estimates ADD COLUMN gated_pairs INTEGER;
ALTER TABLE estimates ADD COLUMN ambiguous_rejected INTEGER;
ALTER TABLE estimates ADD COLUMN misassociation_rate REAL;
