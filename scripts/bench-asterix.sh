#!/usr/bin/env bash
# ASTERIX decoding speed, gridlock beside asterix-decoder (CroatiaControl's C++ decoder
# through its Python module) on the same octets: the shipped capture's CAT048 blocks
# repeated 200 times. Prints records/s and MB/s for each.
set -euo pipefail
cd "$(dirname "$0")/.."
work="${TMPDIR:-/tmp}/gridlock-bench-asterix"
mkdir -p "$work"
GRIDLOCK_BENCH_DUMP="$work/cat048.raw" cargo bench --bench asterix -- --noplot 2>&1 \
  | grep -E "^cat048|time:|thrpt:"
venv="$work/venv"
[ -x "$venv/bin/python" ] || { python3 -m venv "$venv" && "$venv/bin/pip" install --quiet asterix-decoder==0.7.11; }
"$venv/bin/python" - "$work/cat048.raw" <<'PY'
import sys, time
import asterix
data = open(sys.argv[1], "rb").read()
best = None
for _ in range(5):
    t = time.perf_counter()
    records = asterix.parse(data)
    dt = time.perf_counter() - t
    best = dt if best is None else min(best, dt)
n = len(records)
print(f"asterix-decoder parse: {n} records, {len(data)} octets in {best*1e3:.1f} ms (best of 5): "
      f"{n/best:,.0f} records/s, {len(data)/best/1e6:.1f} MB/s")
PY
t0=$(date +%s.%N)
target/release/gridlock decode "$work/cat048.raw" > "$work/decoded.ndjson"
t1=$(date +%s.%N)
python3 -c "import sys; n=sum(1 for _ in open(sys.argv[1])); dt=$t1-$t0; import os; b=os.path.getsize(sys.argv[2]); print(f'gridlock decode (to NDJSON, whole process): {n} records in {dt*1e3:.0f} ms: {n/dt:,.0f} records/s, {b/dt/1e6:.1f} MB/s')" "$work/decoded.ndjson" "$work/cat048.raw"
