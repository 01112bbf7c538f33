-- A reference aircraft may be named because its CAT021 quality indicators fell below
-- the configured minimum (registration::integrity::references, `quality`), with the
-- indicator that fell short. SQLite cannot alter a CHECK: the table is rebuilt.
CREATE TABLE run_excluded_references_v2 (
    run_id    INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    position  INTEGER NOT NULL,
    target    TEXT NOT NULL,
    reason    TEXT NOT NULL CHECK (reason IN ('offset', 'time', 'quality')),
    statistic REAL NOT NULL,
    threshold REAL NOT NULL,
    radars    INTEGER NOT NULL,
    pairs     INTEGER NOT NULL,
    indicator TEXT CHECK (indicator IN ('nacp', 'nucp', 'nic', 'sil')),
    CHECK ((reason = 'quality') = (indicator IS NOT NULL)),
    PRIMARY KEY (run_id, position)
);
INSERT INTO run_excluded_references_v2
    (run_id, position, target, reason, statistic, threshold, radars, pairs)
    SELECT run_id, position, target, reason, statistic, threshold, radars, pairs
    FROM run_excluded_references;
DROP TABLE run_excluded_references;
ALTER TABLE run_excluded_references_v2 RENAME TO run_excluded_references;
