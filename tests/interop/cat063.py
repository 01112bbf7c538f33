"""gridlock's CAT063 sensor status decoded by asterix-decoder (and by tshark when it is
installed): every bias item equal to what /api/v1/biases serves, within one LSB.

1. The five-radar scenario (GPS/ADS-B references: every estimate absolute), with SAC/SIC
   25/201-205 on its radars, is posted as JSON and registered.
2. The CAT063 the service sends (at once on the run, then every period) is read until
   every radar is said operational; asterix-decoder's reading of each record must give
   the radar's range offset (I063/080 SRB, NM), range gain (SRG, zero where the model
   holds it there), azimuth offset (I063/081) and time offset (I063/070, only where
   estimated); this system's SAC/SIC in I063/010. A radar with a primary channel
   (`[radar.psr]`, config/scenarios/psr.toml) whose `ID/psr` estimate is accepted must
   give the channel's range offset and gain in I063/090 (PRB, PRG) and its azimuth
   offset in I063/091; any other radar no PSR item.
3. gridlock decode reads the same records with the same values, and so does tshark.

usage: python cat063.py GRIDLOCK_BINARY SCENARIO.toml WORK_DIR"""

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request

import asterix

from common import Checker, flatten, gridlock_decode, write_pcap
from output import receive_for, tshark_fields, tshark_values, wait_for

NM = 1852.0
SRB_LSB, SRG_LSB, ANGLE_LSB, TSB_LSB = 1 / 128, 1e-5, 360 / 65536, 1.0


def http(base, path, body=None, ctype="application/json"):
    req = urllib.request.Request(base + path, data=body, method="POST" if body is not None else "GET")
    if body is not None:
        req.add_header("Content-Type", ctype)
    with urllib.request.urlopen(req, timeout=120) as r:
        return json.loads(r.read())


def with_sac_sic(scenario, work):
    """The scenario with SAC 25, SIC 201, 202, ... on its radars, in file order."""
    text = open(scenario).read()
    parts = text.split("[[radar]]\n")
    out = parts[0] + "".join(f"[[radar]]\nsac = 25\nsic = {201 + i}\n{p}" for i, p in enumerate(parts[1:]))
    path = os.path.join(work, "cat063-scenario.toml")
    open(path, "w").write(out)
    return path


def main():
    gridlock, scenario, work = sys.argv[1:4]
    os.makedirs(work, exist_ok=True)
    config = with_sac_sic(scenario, work)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    db = os.path.join(work, "cat063.db")
    for f in (db, db + "-wal", db + "-shm"):
        if os.path.exists(f):
            os.remove(f)
    env = dict(os.environ,
               GRIDLOCK_SERVER__HTTP="127.0.0.1:0",
               GRIDLOCK_SERVER__TCP="127.0.0.1:0",
               GRIDLOCK_SERVER__DATABASE=f"sqlite://{db}",
               GRIDLOCK_REGISTRATION__INTERVAL_S="100000",
               GRIDLOCK_ASTERIX__CAT063_DESTINATIONS=f'["127.0.0.1:{sink.getsockname()[1]}"]',
               GRIDLOCK_ASTERIX__CAT063_PERIOD_S="0.5")
    sim = os.path.join(work, "cat063-sim")
    subprocess.run([gridlock, "simulate", "--scenario", scenario, "--out", sim], check=True,
                   capture_output=True)
    log_path = os.path.join(work, "cat063-server.log")
    log = open(log_path, "w")
    server = subprocess.Popen([gridlock, "--log-json", "serve", "--config", config], env=env, stderr=log)
    try:
        def started():
            if server.poll() is not None:
                raise SystemExit(f"gridlock exited: {open(log_path).read()}")
            for line in open(log_path):
                if "gridlock listening" in line:
                    return json.loads(line)["fields"]
            return None
        base = "http://" + wait_for("gridlock to start", started)["http_addr"]
        check = Checker("gridlock CAT063 -> asterix-decoder")

        # 1. Estimates for every radar.
        plots = open(os.path.join(sim, "plots.ndjson"), "rb").read()
        http(base, "/api/v1/plots", plots, "application/x-ndjson")
        http(base, "/api/v1/reference", open(os.path.join(sim, "reference.ndjson"), "rb").read(),
             "application/x-ndjson")
        n_sim = plots.count(b"\n")
        wait_for("simulated plots", lambda: http(base, "/api/v1/stats")["plots_accepted"] >= n_sim)
        http(base, "/api/v1/registration/run", b"")
        biases = {b["radar"]: b for b in http(base, "/api/v1/biases")["biases"]}
        # A primary channel has no SAC/SIC of its own: it goes out in its radar's record.
        radars = {r["sic"]: r["id"] for r in http(base, "/api/v1/radars")["radars"]
                  if r.get("sic") is not None}

        # 2. The status of every radar, operational.
        latest, datagrams, with_psr = {}, [], []
        deadline = time.monotonic() + 60
        while (len(latest) < len(radars)
               or any(flatten(r["I060"])["CON"] != 0 for r in latest.values())):
            if time.monotonic() > deadline:
                raise SystemExit(f"no operational CAT063 for every radar: {latest}")
            for d in receive_for(sink, 0.6):
                datagrams.append(d)
                for rec in asterix.parse(d):
                    check.eq("category", 63, rec["category"])
                    latest[flatten(rec["I050"])["SIC"]] = rec
        for sic, rec in sorted(latest.items()):
            radar = radars[sic]
            b, f = biases[radar], {k: flatten(v) for k, v in rec.items() if k.startswith("I")}
            p = b["params"]
            check.eq(f"{radar} accepted", "accepted", b["status"])
            check.eq(f"{radar} I010", json.dumps({"SAC": 0, "SIC": 1}), json.dumps(f["I010"], sort_keys=True))
            check.eq(f"{radar} I050 SAC", 25, f["I050"]["SAC"])
            check.eq(f"{radar} SRB (NM)", p["range_offset_m"] / NM, f["I080"]["SRB"], SRB_LSB)
            check.eq(f"{radar} SRG", p.get("range_gain") or 0.0, f["I080"]["SRG"], SRG_LSB)
            check.eq(f"{radar} SAB (deg)", p["azimuth_offset_deg"], f["I081"]["SAB"], ANGLE_LSB)
            if p.get("time_offset_s") is None:
                check.true(f"{radar}: no I063/070 for a time offset not estimated", "I070" not in f)
            else:
                check.eq(f"{radar} TSB (ms)", p["time_offset_s"] * 1e3, f["I070"]["TSB"], TSB_LSB)
            psr = biases.get(radar + "/psr")
            if psr is not None and psr["status"] == "accepted" and psr["datum"] == "absolute":
                q = psr["params"]
                check.eq(f"{radar} PRB (NM)", q["range_offset_m"] / NM, f["I090"]["PRB"], SRB_LSB)
                check.eq(f"{radar} PRG", q.get("range_gain") or 0.0, f["I090"]["PRG"], SRG_LSB)
                check.eq(f"{radar} PAB (deg)", q["azimuth_offset_deg"], f["I091"]["PAB"], ANGLE_LSB)
                check.true(f"{radar}: no I063/092", "I092" not in f)
                with_psr.append(radar)
            else:
                check.true(f"{radar}: no PSR item", not {"I090", "I091", "I092"} & set(f))
        print(f"  {len(latest)} radars' CAT063 equal to /api/v1/biases within one LSB "
              f"({len(with_psr)} with their primary's set; {len(datagrams)} datagrams read)")

        # 3. gridlock and tshark read the same records.
        pcap = os.path.join(work, "gridlock-cat063.pcap")
        write_pcap(pcap, datagrams)
        ours = [r for r in gridlock_decode(gridlock, pcap) if r.get("category") == 63]
        theirs = [rec for d in datagrams for rec in asterix.parse(d)]
        check.eq("gridlock decode: records", len(theirs), len(ours))
        for n, (g, t) in enumerate(zip(ours, theirs)):
            t = {k: flatten(v) for k, v in t.items() if k.startswith("I")}
            for item, name in (("I080", "SRB"), ("I080", "SRG"), ("I081", "SAB"), ("I070", "TSB"),
                               ("I090", "PRB"), ("I090", "PRG"), ("I091", "PAB")):
                if item in t:
                    check.eq(f"record {n} {item}/{name}", t[item][name], g[item][name], 1e-9)
            check.eq(f"record {n} CON", t["I060"]["CON"], g["I060"]["CON"])
        packets = tshark_fields(pcap)
        if packets is None:
            print("  tshark not installed: skipped")
        else:
            for field, item, name in [("063_080_SRB", "I080", "SRB"), ("063_080_SRG", "I080", "SRG"),
                                      ("063_081_VALUE", "I081", "SAB"), ("063_090_PRB", "I090", "PRB"),
                                      ("063_090_PRG", "I090", "PRG"), ("063_091_VALUE", "I091", "PAB")]:
                values = [float(v) for v in tshark_values(packets, field)]
                expected = [g[item][name] for g in ours if item in g]
                check.eq(f"tshark {field} count", len(expected), len(values))
                for n, (a, b) in enumerate(zip(expected, values)):
                    check.eq(f"tshark {field} #{n}", a, b, 1e-6)
            print(f"  tshark read the same {len(ours)} CAT063 records")
        ok = check.finish()
    finally:
        server.terminate()
        server.wait(timeout=30)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
