-- One row rewritten to learn whether the database takes writes again after a failed one
-- (a full disk freed): readiness stays 503 until a write succeeds.
CREATE TABLE write_probe (
    id         INTEGER PRIMARY KEY CHECK (id = 1),
    written_at TEXT NOT NULL
);
