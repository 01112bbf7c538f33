"""gridlock's ASTERIX output decoded by asterix-decoder (and by tshark when it is
installed) with equal values.

1. A two-radar scenario is posted as JSON and registered, so radar B has a correction
   in force (A, the master without references, has none).
2. The real capture is replayed over UDP; radar A is its SIC 201, radar B its SIC 204.
   Every re-emitted CAT048 record must equal the one received, item for item, except
   I040 (and I042), which must be the bias-corrected position that the served estimate
   gives, within one LSB.
3. The CAT062 tracks must be those of /api/v1/tracks: time, position, velocity, address,
   flight level, each within its LSB.

usage: python output.py GRIDLOCK_BINARY CAPTURE.pcap SCENARIO.toml WORK_DIR"""

import json
import math
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request

import asterix

from common import Checker, flatten, udp_payloads, write_pcap

NM = 1852.0


def http(base, path, body=None, ctype="application/json"):
    req = urllib.request.Request(base + path, data=body, method="POST" if body is not None else "GET")
    if body is not None:
        req.add_header("Content-Type", ctype)
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())


def wait_for(what, cond, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    raise SystemExit(f"timed out waiting for {what}")


def receive_all(sock, quiet_s):
    """Every datagram until the socket has been quiet for quiet_s."""
    out = []
    sock.settimeout(quiet_s)
    while True:
        try:
            out.append(sock.recv(65536))
        except socket.timeout:
            return out


def receive_for(sock, seconds):
    """Every datagram that arrives within the next `seconds`."""
    out, deadline = [], time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            out.append(sock.recv(65536))
        except socket.timeout:
            break
    return out


def corrected(site, bias, rho_nm, theta_deg):
    """The flat-frame correction (METHOD.md): remove offset and gain, rotate back, put the
    plot at the true site, and measure it again from the configured one."""
    rho = (rho_nm * NM - bias.get("range_offset_m", 0.0)) / (1.0 + bias.get("range_gain", 0.0))
    theta = math.radians(theta_deg - bias.get("azimuth_offset_deg", 0.0))
    x = site[0] + bias.get("site_east_m", 0.0) + rho * math.sin(theta)
    y = site[1] + bias.get("site_north_m", 0.0) + rho * math.cos(theta)
    dx, dy = x - site[0], y - site[1]
    return math.hypot(dx, dy) / NM, math.degrees(math.atan2(dx, dy)) % 360.0


def tshark_fields(pcap):
    """tshark's reading of a pcap of ASTERIX (port 8600), or None without tshark."""
    if shutil.which("tshark") is None:
        return None
    out = subprocess.run(["tshark", "-r", pcap, "-d", "udp.port==8600,asterix", "-T", "json",
                          "--no-duplicate-keys"],
                         check=True, capture_output=True).stdout
    return json.loads(out)


def tshark_values(packets, suffix):
    """Every value of the fields whose name ends with `suffix`, in packet order."""
    found = []

    def walk(node):
        if isinstance(node, dict):
            for k, v in node.items():
                if k.endswith(suffix):
                    found.extend(v if isinstance(v, list) else [v])
                else:
                    walk(v)
        elif isinstance(node, list):
            for x in node:
                walk(x)
    walk(packets)
    return found


def main():
    gridlock, capture, scenario, work = sys.argv[1:5]
    os.makedirs(work, exist_ok=True)
    sink48 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink48.bind(("127.0.0.1", 0))
    sink62 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink62.bind(("127.0.0.1", 0))
    db = os.path.join(work, "output.db")
    for f in (db, db + "-wal", db + "-shm"):
        if os.path.exists(f):
            os.remove(f)
    env = dict(os.environ,
               GRIDLOCK_SERVER__HTTP="127.0.0.1:0",
               GRIDLOCK_SERVER__TCP="127.0.0.1:0",
               GRIDLOCK_SERVER__DATABASE=f"sqlite://{db}",
               GRIDLOCK_REGISTRATION__INTERVAL_S="100000",
               GRIDLOCK_SERVER__TRACK_TIMEOUT_S="100000",
               GRIDLOCK_ASTERIX__UDP='["127.0.0.1:0"]',
               GRIDLOCK_ASTERIX__CAT048_DESTINATIONS=f'["127.0.0.1:{sink48.getsockname()[1]}"]',
               GRIDLOCK_ASTERIX__CAT062_DESTINATIONS=f'["127.0.0.1:{sink62.getsockname()[1]}"]',
               GRIDLOCK_ASTERIX__CAT062_PERIOD_S="0.3")
    sim = os.path.join(work, "sim")
    subprocess.run([gridlock, "simulate", "--scenario", scenario, "--out", sim], check=True)
    log_path = os.path.join(work, "output-server.log")
    log = open(log_path, "w")
    server = subprocess.Popen([gridlock, "--log-json", "serve", "--config", scenario],
                              env=env, stderr=log)
    try:
        def started():
            if server.poll() is not None:
                raise SystemExit(f"gridlock exited: {open(log_path).read()}")
            for line in open(log_path):
                if "gridlock listening" in line:
                    return json.loads(line)["fields"]
            return None
        listening = wait_for("gridlock to start", started)
        base = "http://" + listening["http_addr"]
        udp = listening["asterix_udp"].strip("[]")
        check = Checker("gridlock output -> asterix-decoder")

        # 1. A correction for B.
        http(base, "/api/v1/plots", open(os.path.join(sim, "plots.ndjson"), "rb").read(), "application/x-ndjson")
        n_sim = sum(1 for _ in open(os.path.join(sim, "plots.ndjson")))
        wait_for("simulated plots", lambda: http(base, "/api/v1/stats")["plots_accepted"] >= n_sim)
        http(base, "/api/v1/registration/run", b"")
        biases = {b["radar"]: b for b in http(base, "/api/v1/biases")["biases"]}
        radars = {r["id"]: r for r in http(base, "/api/v1/radars")["radars"]}
        check.eq("B is accepted", "accepted", biases["B"]["status"])
        # The corrections in force: a parameter without data (null) and a radar with no
        # estimate in force (the uncalibrated master A) are not corrected.
        params = {k: {n: v for n, v in biases[k].get("params", {}).items() if v is not None}
                  for k in biases}
        print(f"  correction in force for B: {params['B']}")

        # 2. The capture through the service.
        subprocess.run([gridlock, "replay", capture, "--to", f"udp://{udp}", "--speed", "0"],
                       check=True, capture_output=True)
        sent = [rec for _, p in udp_payloads(capture) for rec in asterix.parse(p)
                if rec["category"] == 48]
        wait_for("the capture", lambda: http(base, "/api/v1/stats")["asterix"]["cat048_records"] >= len(sent))
        out48 = receive_all(sink48, 1.0)
        by_sic = {201: "A", 204: "B"}
        expected = [r for r in sent if flatten(r["I010"])["SIC"] in by_sic]
        got = [rec for d in out48 for rec in asterix.parse(d)]
        check.eq("re-emitted CAT048 records", len(expected), len(got))
        for n, (e, g) in enumerate(zip(expected, got)):
            radar = by_sic[flatten(e["I010"])["SIC"]]
            site = (radars[radar]["site"]["x_m"], radars[radar]["site"]["y_m"])
            items = sorted(k for k in e if k.startswith("I"))
            check.eq(f"record {n} items", items, sorted(k for k in g if k.startswith("I")))
            for item in items:
                if item in ("I040", "I042"):
                    continue
                check.eq(f"record {n} {item}", json.dumps(flatten(e[item]), sort_keys=True),
                         json.dumps(flatten(g.get(item, {})), sort_keys=True))
            ei, gi = flatten(e["I040"]), flatten(g["I040"])
            rho, theta = corrected(site, params[radar], ei["RHO"], ei["THETA"])
            check.eq(f"record {n} ({radar}) corrected RHO", rho, gi["RHO"], 1 / 256)
            dtheta = (gi["THETA"] - theta + 180.0) % 360.0 - 180.0
            check.eq(f"record {n} ({radar}) corrected THETA", 0.0, dtheta, 360 / 65536)
            if radar == "B":
                check.true(f"record {n}: B's position was corrected", abs(gi["RHO"] - ei["RHO"]) > 0.1)
            if "I042" in e:
                gx = flatten(g["I042"])
                x = rho * math.sin(math.radians(theta))
                y = rho * math.cos(math.radians(theta))
                check.eq(f"record {n} corrected I042 X", x, gx["X"], 1 / 128)
                check.eq(f"record {n} corrected I042 Y", y, gx["Y"], 1 / 128)

        # 3. CAT062 against the served tracks (static now: no more input).
        tracks = {t["target"]: t for t in http(base, "/api/v1/tracks")["tracks"]}
        receive_for(sink62, 0.5)
        # Two periods after the tracks were read: every track is in them.
        out62 = wait_for("CAT062", lambda: receive_for(sink62, 0.7))
        records = [rec for d in out62 for rec in asterix.parse(d)]
        check.true("CAT062 records", len(records) > 0)
        by_number = {}
        for r in records:
            by_number[flatten(r["I040"])["TrkN"]] = r
        matched = 0
        for r in by_number.values():
            f = {k: flatten(v) for k, v in r.items() if k.startswith("I")}
            addr = f.get("I380", {}).get("ADR", {})
            addr = addr.get("ADR") if isinstance(addr, dict) else addr
            if addr is None:
                continue
            t = tracks.get(str(addr).upper())
            check.true(f"track {addr} served", t is not None)
            if t is None:
                continue
            matched += 1
            check.eq(f"{addr} SAC/SIC", json.dumps({"SAC": 0, "SIC": 1}), json.dumps(f["I010"], sort_keys=True))
            check.eq(f"{addr} ToT", t["time"] % 86400, f["I070"]["ToT"], 1 / 128)
            check.eq(f"{addr} X", t["x_m"], f["I100"]["X"], 0.5)
            check.eq(f"{addr} Y", t["y_m"], f["I100"]["Y"], 0.5)
            check.eq(f"{addr} Vx", t["vx_mps"], f["I185"]["Vx"], 0.25)
            check.eq(f"{addr} Vy", t["vy_mps"], f["I185"]["Vy"], 0.25)
            check.true(f"{addr} lat/lon present", "I105" in f)
            if "alt_m" in t:
                check.eq(f"{addr} MFL (ft)", t["alt_m"] / 0.3048, f["I136"]["MFL"], 25.0)
        check.true("tracks with an address matched", matched >= 5)
        print(f"  {len(got)} CAT048 records re-emitted, {len(by_number)} CAT062 tracks ({matched} by address)")

        # tshark, when present, reads the same output.
        pcap = os.path.join(work, "gridlock-output.pcap")
        write_pcap(pcap, out48 + out62[:5])
        packets = tshark_fields(pcap)
        if packets is None:
            print("  tshark not installed: skipped")
        else:
            cat62 = [rec for d in out62[:5] for rec in asterix.parse(d)]
            for field, values, item, name, scale in [
                ("048_040_RHO", got, "I040", "RHO", 1),
                ("048_040_THETA", got, "I040", "THETA", 1),
                ("062_070_VALUE", cat62, "I070", "ToT", 1),
                ("062_100_X", cat62, "I100", "X", 1),
                ("062_100_Y", cat62, "I100", "Y", 1),
                ("062_185_VX", cat62, "I185", "Vx", 1),
                ("062_185_VY", cat62, "I185", "Vy", 1),
                ("062_136_VALUE", cat62, "I136", "MFL", 100),
            ]:
                theirs = [float(v) * scale for v in tshark_values(packets, field)]
                ours = [flatten(r[item])[name] for r in values if item in r]
                check.eq(f"tshark {field} count", len(ours), len(theirs))
                for n, (a, b) in enumerate(zip(ours, theirs)):
                    check.eq(f"tshark {field} #{n}", a, b, 1e-6)
            print(f"  tshark read the same {len(got)} CAT048 and {len(cat62)} CAT062 records")
        ok = check.finish()
    finally:
        server.terminate()
        server.wait(timeout=30)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
