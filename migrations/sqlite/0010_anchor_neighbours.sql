-- Which anchored neighbours an anchor was calibrated with, together with its own
-- GPS/ADS-B references (sequential mode; chained estimates carry their anchor's), in order.
CREATE TABLE estimate_anchor_neighbours (
    estimate_id INTEGER NOT NULL REFERENCES estimates(id) ON DELETE CASCADE,
    position    INTEGER NOT NULL,
    radar       TEXT NOT NULL,
    PRIMARY KEY (estimate_id, position)
);
