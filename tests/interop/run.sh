#!/usr/bin/env bash
# Interoperability with ASTERIX codecs written by others, each from its registry into
# its own virtual environment (both install a Python package named `asterix`):
#   asterix-decoder (CroatiaControl, C++): reads the real capture and gridlock's output
#     (corrected CAT048, CAT062 tracks, CAT063 sensor status);
#   libasterix (Zoran Bošnjak, pure Python): writes traffic gridlock must read;
#   tshark (Wireshark's dissector, Debian package): reads gridlock's output too.
# usage: tests/interop/run.sh GRIDLOCK_BINARY
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
gridlock="$(cd "$(dirname "$1")" && pwd)/$(basename "$1")"
work="${TMPDIR:-/tmp}/gridlock-interop"
mkdir -p "$work"

venv() {
  local dir="$work/venv-$1"
  [ -x "$dir/bin/python" ] && "$dir/bin/python" -c "import asterix" 2>/dev/null \
    || { python3 -m venv "$dir" && "$dir/bin/pip" install --quiet "$2"; }
  echo "$dir/bin/python"
}
decoder="$(venv decoder asterix-decoder==0.7.11)"
libasterix="$(venv libasterix libasterix==0.36.3)"

if ! command -v tshark >/dev/null 2>&1; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y --no-install-recommends tshark >/dev/null 2>&1 \
    || { apt-get update >/dev/null && apt-get install -y --no-install-recommends tshark >/dev/null; }
fi

cd "$here"
"$decoder" conformance.py "$gridlock" ../data/asterix/cat_034_048.pcap
for seed in 1 2 3; do
  "$libasterix" libasterix_encode.py "$gridlock" "$work" "$seed"
done
"$decoder" output.py "$gridlock" ../data/asterix/cat_034_048.pcap two-radar-asterix.toml "$work"
"$decoder" cat063.py "$gridlock" ../../config/scenarios/five-radar.toml "$work"
"$decoder" cat063.py "$gridlock" ../../config/scenarios/psr.toml "$work"
