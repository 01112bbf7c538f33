"""Cuts the wgs84-paris scenario's flights out of the `traffic` quickstart sample.

python3 config/scenarios/data/make-subset.py ../shared/data/trajectories/quickstart.json.gz
keeps the airborne state vectors from 59 to 81 minutes after the first sample, with only
the fields the simulator reads, so the project's tests need no data outside it.
"""
import gzip
import json
import sys

data = json.load(gzip.open(sys.argv[1]))
t0 = min(x["timestamp"] for x in data)
lo, hi = t0 + (3600 - 60) * 1000, t0 + (3600 + 1200 + 60) * 1000
keep = [
    {
        "timestamp": x["timestamp"],
        "icao24": x["icao24"],
        "latitude": round(x["latitude"], 6),
        "longitude": round(x["longitude"], 6),
        "altitude": x["altitude"],
    }
    for x in data
    if lo <= x["timestamp"] <= hi
    and x["latitude"] is not None
    and x["altitude"] is not None
    and not x.get("onground")
]
with gzip.open("config/scenarios/data/paris-2021-10-07-subset.json.gz", "wt") as f:
    json.dump(keep, f, separators=(",", ":"))
