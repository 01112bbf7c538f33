-- As migrations/sqlite/0011: the row a recovering writer rewrites.
CREATE TABLE write_probe (
    id         BIGINT PRIMARY KEY CHECK (id = 1),
    written_at TEXT NOT NULL
);
