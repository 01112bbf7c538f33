#!/usr/bin/env bash
# Database growth per stored estimate: serves config/default.toml on loopback with a
# fresh SQLite file, streams the five-radar scenario (plots and references), runs N
# registrations, checkpoints the WAL and divides the file size by the estimate rows.
#   scripts/db-growth.sh [RUNS]      (GRIDLOCK_BIN overrides the binary)
set -euo pipefail
runs=${1:-200}
bin=${GRIDLOCK_BIN:-target/release/gridlock}
dir=$(mktemp -d)
trap 'kill "$pid" 2>/dev/null || true; rm -rf "$dir"' EXIT
export GRIDLOCK_SERVER__HTTP=127.0.0.1:18480 GRIDLOCK_SERVER__TCP=127.0.0.1:18481
export GRIDLOCK_SERVER__DATABASE="sqlite://$dir/g.db" GRIDLOCK_REGISTRATION__INTERVAL_S=100000
"$bin" serve --config config/default.toml 2>"$dir/log" &
pid=$!
until curl -sf http://127.0.0.1:18480/readyz >/dev/null; do sleep 0.2; done
"$bin" simulate --scenario config/scenarios/five-radar.toml --out "$dir/sim" >/dev/null
"$bin" simulate --scenario config/scenarios/five-radar.toml --to tcp://127.0.0.1:18481 2>/dev/null
curl -sf -H 'content-type: application/x-ndjson' --data-binary @"$dir/sim/reference.ndjson" \
    http://127.0.0.1:18480/api/v1/reference >/dev/null
for _ in $(seq "$runs"); do
    curl -sf -X POST http://127.0.0.1:18480/api/v1/registration/run >/dev/null
done
kill -INT "$pid"; wait "$pid" || true
sqlite3 "$dir/g.db" "PRAGMA wal_checkpoint(TRUNCATE);" >/dev/null
rows=$(sqlite3 "$dir/g.db" "SELECT COUNT(*) FROM estimates;")
bytes=$(stat -c %s "$dir/g.db")
echo "$rows estimate rows in $bytes bytes: $((bytes / rows)) bytes per row"
