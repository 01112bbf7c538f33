-- As migrations/sqlite/0010: which anchored neighbours an anchor was calibrated with.
CREATE TABLE estimate_anchor_neighbours (
    estimate_id BIGINT NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    position    BIGINT NOT NULL,
    radar       TEXT NOT NULL,
    PRIMARY KEY (estimate_id, position)
);
