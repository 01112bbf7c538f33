-- As migrations/sqlite/0017: `quality` is a reason a reference aircraft was named, with
-- the CAT021 indicator that fell short.
ALTER TABLE run_excluded_references DROP CONSTRAINT run_excluded_references_reason_check;
ALTER TABLE run_excluded_references ADD CONSTRAINT run_excluded_references_reason_check
    CHECK (reason IN ('offset', 'time', 'quality'));
ALTER TABLE run_excluded_references ADD COLUMN indicator TEXT
    CHECK (indicator IN ('nacp', 'nucp', 'nic', 'sil'));
ALTER TABLE run_excluded_references ADD CONSTRAINT run_excluded_references_indicator_check2
    CHECK ((reason = 'quality') = (indicator IS NOT NULL));
