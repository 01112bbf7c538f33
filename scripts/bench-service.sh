#!/usr/bin/env bash
# Service benchmarks on loopback, load from a second process (figures in docs/SERVICE.md):
#   sustained TCP NDJSON ingest (one connection, then five stations on one each),
#   memory per buffered plot, HTTP batch ingest,
#   plot-to-track latency at a steady rate, one registration run over an hour of
#   five-radar traffic.
# Usage: scripts/bench-service.sh [REPEAT]   (REPEAT copies of the 1500 s scenario)
#        GRIDLOCK_BIN=/path/to/gridlock scripts/bench-service.sh   (another build, e.g. an
#        older commit's, for a side-by-side comparison; nothing is built then)
set -euo pipefail
cd "$(dirname "$0")/.."
REPEAT=${1:-100}
BIN=${GRIDLOCK_BIN:-target/release/gridlock}
SCENARIO=config/scenarios/five-radar.toml
[ -n "${GRIDLOCK_BIN:-}" ] || cargo build --release --quiet
DIR=$(mktemp -d)
HTTP=127.0.0.1:18080
TCP=127.0.0.1:17001
PID=
trap '[ -n "$PID" ] && kill $PID 2>/dev/null; rm -rf "$DIR"' EXIT

start() { # window_s
  GRIDLOCK_SERVER__HTTP=$HTTP GRIDLOCK_SERVER__TCP=$TCP \
  GRIDLOCK_SERVER__DATABASE="sqlite://$DIR/bench-$1.db" \
  GRIDLOCK_REGISTRATION__INTERVAL_S=100000 GRIDLOCK_REGISTRATION__WINDOW_S=$1 \
  GRIDLOCK_REGISTRATION__BUFFER_MAX_PLOTS=5000000 RUST_LOG=warn \
    $BIN serve --config $SCENARIO &
  PID=$!
  for _ in $(seq 100); do curl -sf http://$HTTP/healthz >/dev/null && return; sleep 0.1; done
  echo "service did not start" >&2; exit 1
}
stop() { kill -TERM $PID; wait $PID || true; PID=; }
stat() { python3 -c "
import json, sys, urllib.request
s = json.load(urllib.request.urlopen('http://$HTTP/api/v1/stats'))
print(s['$1'] if '$1' != 'all' else json.dumps(s))"; }
rss_kb() { awk '/VmRSS/ {print $2}' /proc/$PID/status; }
now() { date +%s.%N; }
calc() { python3 -c "print($1)"; }

$BIN simulate --scenario $SCENARIO --out "$DIR/sim"
PER=$(wc -l < "$DIR/sim/plots.ndjson")

echo "== TCP ingest: $((PER * REPEAT)) plots ($REPEAT x $PER), everything kept in the buffer"
start 1e9
RSS0=$(rss_kb)
T0=$(now)
$BIN simulate --scenario $SCENARIO --to tcp://$TCP --repeat "$REPEAT"
while [ "$(stat plots_accepted)" -lt $((PER * REPEAT)) ]; do sleep 0.02; done
T1=$(now)
echo "sustained TCP ingest until all accepted: $(calc "f'{$PER*$REPEAT/($T1-$T0):.0f} plots/s over {$T1-$T0:.2f} s'")"
RSS1=$(rss_kb); BUF=$(stat buffer_plots)
echo "resident memory $((RSS0 / 1024)) MiB idle, $((RSS1 / 1024)) MiB with $BUF buffered plots: $(calc "round(($RSS1-$RSS0)*1024/$BUF)") bytes per buffered plot"

stop

echo "== TCP ingest from five stations, one connection each: $((PER * REPEAT * 4)) plots"
start 1e9
T0=$(now)
$BIN simulate --scenario $SCENARIO --to tcp://$TCP --repeat $((REPEAT * 4)) --connections 5
while [ "$(stat plots_accepted)" -lt $((PER * REPEAT * 4)) ]; do sleep 0.02; done
T1=$(now)
echo "sustained TCP ingest from five stations until all accepted: $(calc "f'{$PER*$REPEAT*4/($T1-$T0):.0f} plots/s over {$T1-$T0:.2f} s'")"
stop

start 1e9
echo "== HTTP batch ingest: 50 x 10 000-plot NDJSON batches, one client"
head -n 10000 "$DIR/sim/plots.ndjson" > "$DIR/batch.ndjson"
BEFORE=$(stat plots_accepted)
T0=$(now)
for _ in $(seq 50); do
  curl -s -o /dev/null -H 'content-type: application/x-ndjson' --data-binary @"$DIR/batch.ndjson" http://$HTTP/api/v1/plots
done
while [ "$(stat plots_accepted)" -lt $((BEFORE + 500000)) ]; do sleep 0.02; done
T1=$(now)
echo "HTTP batch ingest: $(calc "f'{500000/($T1-$T0):.0f} plots/s'")"
stop

echo "== latency at a steady 100 000 plots/s, and a registration run over an hour of traffic"
start 3600
$BIN simulate --scenario $SCENARIO --to tcp://$TCP --repeat 3 --rate 100000
while [ "$(stat plots_accepted)" -lt $((PER * 3)) ]; do sleep 0.02; done
stat all
curl -sf -X POST http://$HTTP/api/v1/registration/run -o "$DIR/run.json" -w 'POST /api/v1/registration/run answered in %{time_total} s\n'
python3 -c "
import json
r = json.load(open('$DIR/run.json'))['run']
print(f\"run {r['run_id']}: {r['plots']} plots in the window, {r['accepted']} of 5 radars accepted, engine+storage {r['duration_ms']:.0f} ms\")"
stop
