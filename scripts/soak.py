#!/usr/bin/env python3
"""Soak / load test on loopback: runs `gridlock serve` on a fresh database, drives it
from a second process (`gridlock simulate --to tcp://` streaming the five-radar scenario
at a fixed plot rate) for a fixed time, samples it every few seconds, stops everything by
itself, and reports: plots accepted and refused, resident memory over time (and whether
it levelled off), registration run durations, plot-to-track latency p50/p99.

The scenario repeats with its times shifted by its length, so data time runs far faster
than at a real network's rate; the registration window is therefore opened wide
(`--window-s`, default 1e9) so that the buffer fills to its cap (`--buffer-max-plots`,
default the service's 2 000 000) and every periodic run works on a full buffer, the
service's worst steady state.

usage: python3 scripts/soak.py [--minutes 10] [--rate 300000] [--sample-s 10]
                               [--window-s 1e9] [--buffer-max-plots N] [--check]
--check exits non-zero unless every plot sent was accepted, none was refused, the
service answered throughout, at least one registration run completed, resident memory
stayed within 64 MB + 1 KB a buffered plot and grew by at most 25 % once the buffer was
at its cap with a run done, and the plot-to-track p99 was at most 100 ms."""

import argparse
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "gridlock")
SCENARIO = os.path.join(ROOT, "config", "scenarios", "five-radar.toml")
HTTP, TCP = "127.0.0.1:18180", "127.0.0.1:17101"


def get(path):
    with urllib.request.urlopen(f"http://{HTTP}{path}", timeout=10) as r:
        body = r.read()
    return json.loads(body) if path != "/metrics" else body.decode()


def rss_mb(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def refused(metrics):
    return sum(float(l.rsplit(" ", 1)[1]) for l in metrics.splitlines()
               if l.startswith("gridlock_ingest_rejected_total{"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=300_000.0)
    ap.add_argument("--sample-s", type=float, default=10.0)
    ap.add_argument("--window-s", type=float, default=1e9)
    ap.add_argument("--buffer-max-plots", type=int, default=2_000_000)
    ap.add_argument("--check", action="store_true")
    a = ap.parse_args()
    subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    work = tempfile.mkdtemp(prefix="gridlock-soak-")
    sim = os.path.join(work, "sim")
    subprocess.run([BIN, "simulate", "--scenario", SCENARIO, "--out", sim], check=True,
                   stderr=subprocess.DEVNULL)
    per_copy = sum(1 for _ in open(os.path.join(sim, "plots.ndjson")))
    seconds = a.minutes * 60
    repeat = max(1, math.ceil(seconds * a.rate / per_copy))
    env = dict(os.environ, GRIDLOCK_SERVER__HTTP=HTTP, GRIDLOCK_SERVER__TCP=TCP,
               GRIDLOCK_SERVER__DATABASE=f"sqlite://{work}/soak.db", RUST_LOG="warn",
               GRIDLOCK_REGISTRATION__WINDOW_S=str(a.window_s),
               GRIDLOCK_REGISTRATION__BUFFER_MAX_PLOTS=str(a.buffer_max_plots))
    log = open(os.path.join(work, "service.log"), "w")
    server = subprocess.Popen([BIN, "serve", "--config", SCENARIO], env=env, stderr=log)
    load = None
    try:
        for _ in range(200):
            try:
                get("/healthz")
                break
            except OSError:
                time.sleep(0.05)
        else:
            raise SystemExit("service did not start")
        print(f"soak: {a.minutes:g} min at {a.rate:,.0f} plots/s "
              f"({repeat} copies of {per_copy} plots), service pid {server.pid}, work {work}")
        gen_log = open(os.path.join(work, "generator.log"), "w")
        load = subprocess.Popen([BIN, "simulate", "--scenario", SCENARIO, "--to", f"tcp://{TCP}",
                                 "--rate", str(a.rate), "--repeat", str(repeat)],
                                stderr=gen_log, stdout=subprocess.DEVNULL)
        start = time.monotonic()
        deadline = start + seconds * 1.5 + 60
        samples = []
        print(f"{'t_s':>6} {'accepted':>12} {'refused':>8} {'rss_mb':>8} {'buffer':>9} "
              f"{'runs':>5} {'p50_ms':>7} {'p99_ms':>7}")
        next_sample = start
        while True:
            done = load.poll() is not None
            now = time.monotonic()
            if now >= next_sample or done:
                s = get("/api/v1/stats")
                runs = get("/api/v1/runs?limit=1000")["runs"]
                row = dict(t=now - start, accepted=s["plots_accepted"], refused=refused(get("/metrics")),
                           rss=rss_mb(server.pid), buffer=s["buffer_plots"], runs=len(runs),
                           p50=s["latency_ms"]["p50"] or 0.0, p99=s["latency_ms"]["p99"] or 0.0)
                samples.append(row)
                print(f"{row['t']:6.0f} {row['accepted']:12,} {row['refused']:8.0f} {row['rss']:8.1f} "
                      f"{row['buffer']:9,} {row['runs']:5} {row['p50']:7.2f} {row['p99']:7.2f}", flush=True)
                next_sample += a.sample_s
            if done:
                break
            if now > deadline:
                load.kill()
                raise SystemExit("the load generator overran its time bound")
            time.sleep(0.2)
        sent = per_copy * repeat
        # The tail of the stream is still in the queue when the generator exits.
        for _ in range(600):
            if get("/api/v1/stats")["plots_accepted"] >= sent:
                break
            time.sleep(0.1)
        final = get("/api/v1/stats")
        runs = get("/api/v1/runs?limit=1000")["runs"]
        durations = sorted(r["duration_ms"] for r in runs)
        elapsed = samples[-1]["t"]
        half = [r["rss"] for r in samples if r["t"] >= elapsed / 2]
        first = [r["rss"] for r in samples if r["t"] < elapsed / 2]
        print(f"\nsent {sent:,} plots in {elapsed:.0f} s ({sent / elapsed:,.0f} plots/s); "
              f"accepted {final['plots_accepted']:,}; refused {refused(get('/metrics')):.0f}")
        if first and half:
            print(f"resident memory: max {max(first):.1f} MB in the first half, "
                  f"{max(half):.1f} MB in the second (last {half[-1]:.1f} MB)")
        if durations:
            print(f"registration runs: {len(durations)}, duration min {durations[0]:.0f} ms, "
                  f"median {statistics.median(durations):.0f} ms, max {durations[-1]:.0f} ms")
        print(f"plot-to-track latency (last {4096} batches): p50 {final['latency_ms']['p50']:.2f} ms, "
              f"p99 {final['latency_ms']['p99']:.2f} ms")
        print(open(os.path.join(work, "generator.log")).read().strip())
        if a.check:
            problems = []
            if final["plots_accepted"] != sent:
                problems.append(f"accepted {final['plots_accepted']} of {sent}")
            if refused(get("/metrics")) != 0:
                problems.append("plots were refused")
            if not durations:
                problems.append("no registration run completed")
            # Memory: within the budget of a full buffer (measured about 0.8 KB a plot
            # with a run's working copy, docs/SERVICE.md), and level once the buffer is
            # at its cap and a run has been through it.
            budget = 64 + a.buffer_max_plots * 1024 / 1e6
            peak = max(r["rss"] for r in samples)
            if peak > budget:
                problems.append(f"resident memory {peak:.0f} MB beyond {budget:.0f} MB")
            full = [r for r in samples if r["buffer"] >= a.buffer_max_plots and r["runs"] >= 1]
            if not full:
                problems.append("the buffer never reached its cap with a run done")
            elif samples[-1]["rss"] > 1.25 * full[0]["rss"]:
                problems.append(f"resident memory grew from {full[0]['rss']:.0f} MB at its "
                                f"cap to {samples[-1]['rss']:.0f} MB")
            # Latency: the documented objective (p99 8-67 ms over ten minutes at
            # 400 000 plots/s) with room for a busy machine.
            p99 = final["latency_ms"]["p99"]
            if p99 is None or p99 > 100.0:
                problems.append(f"plot-to-track p99 {p99} ms (over 100 ms, or none)")
            if problems:
                raise SystemExit("soak check failed: " + "; ".join(problems))
            print("soak check: ok")
    finally:
        if load is not None and load.poll() is None:
            load.kill()
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()


if __name__ == "__main__":
    main()
