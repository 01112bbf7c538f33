-- Leadership: the instance that may store runs holds the current epoch (one row);
-- every term is kept in leader_epochs, and every run names the epoch and instance that
-- stored it, checked in the run's own transaction (a stale leader cannot store a run).
CREATE TABLE cluster_leader (
    id       INTEGER PRIMARY KEY CHECK (id = 1),
    epoch    INTEGER NOT NULL,
    instance TEXT    NOT NULL
);
CREATE TABLE leader_epochs (
    epoch    INTEGER PRIMARY KEY,
    instance TEXT    NOT NULL,
    taken_at TEXT    NOT NULL
);
ALTER TABLE runs ADD COLUMN epoch INTEGER;
ALTER TABLE runs ADD COLUMN instance TEXT;
