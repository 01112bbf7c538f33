#!/usr/bin/env python3
"""The pairwise benchmark as an analyst would write it in numpy: radar B's range offset,
azimuth offset and site error against radar A (fixed), its plots paired with A's track of
the same target by linear interpolation (gaps up to 12 s), a weighted Gauss-Newton
adjustment in the flat frame (each pair weighted by the inverse of both plots' position
covariance), iterated until the step is below 1e-4 of a sigma, and the covariance.
No robust start, no gate: the least the estimate needs.

    GRIDLOCK_BENCH_DUMP=/tmp/pairwise.toml cargo bench --bench registration -- pairwise
    gridlock simulate --scenario /tmp/pairwise.toml --out /tmp/pairwise
    python3 scripts/lsrm_numpy.py /tmp/pairwise.toml /tmp/pairwise/plots.ndjson
"""
import json
import sys
import time
import tomllib

import numpy as np

MAX_GAP_S = 12.0


def load(config_path, plots_path):
    config = tomllib.load(open(config_path, "rb"))
    sites = {r["id"]: (r["x_m"], r["y_m"], r["range_sigma_m"], np.radians(r["azimuth_sigma_deg"]))
             for r in config["radar"]}
    cols, ids = {}, {}
    for line in open(plots_path):
        p = json.loads(line)
        target = ids.setdefault(p["target"], len(ids))
        cols.setdefault(p["radar"], []).append(
            (target, p["time"], p["range_m"], np.radians(p["azimuth_deg"])))
    return sites, {r: np.array(v) for r, v in cols.items()}


def pair(a, b):
    """Indices into A (k0, k1), interpolation weight, and the B rows that pair."""
    oa = np.lexsort((a[:, 1], a[:, 0]))
    a = a[oa]
    # One sorted key per sample: target, then time (targets 1e6 s apart).
    t0 = a[:, 1].min()
    keys = a[:, 0] * 1e6 + (a[:, 1] - t0)
    kb = b[:, 0] * 1e6 + (b[:, 1] - t0)
    idx = np.searchsorted(keys, kb, side="right")
    ok = (idx > 0) & (idx < len(a))
    idx = np.where(ok, idx, 1)
    k0, k1 = idx - 1, idx
    same = (a[k0, 0] == b[:, 0]) & (a[k1, 0] == b[:, 0])
    gap = a[k1, 1] - a[k0, 1]
    ok &= same & (gap <= MAX_GAP_S) & (gap > 0)
    alpha = (b[:, 1] - a[k0, 1]) / np.where(gap > 0, gap, 1.0)
    return a, k0[ok], k1[ok], alpha[ok], b[ok]


def position(site, r, az):
    return site[0] + r * np.sin(az), site[1] + r * np.cos(az)


def covariance(r, az, sr, sa):
    """Position covariance (xx, xy, yy) of plots at range r, azimuth az."""
    s, c = np.sin(az), np.cos(az)
    xx = (s * sr) ** 2 + (r * c * sa) ** 2
    yy = (c * sr) ** 2 + (r * s * sa) ** 2
    xy = s * c * sr ** 2 - r * r * s * c * sa ** 2
    return xx, xy, yy


def solve_flat(sa_site, sb_site, a, k0, k1, alpha, b):
    xa0, ya0 = position(sa_site, a[k0, 2], a[k0, 3])
    xa1, ya1 = position(sa_site, a[k1, 2], a[k1, 3])
    xr, yr = xa0 * (1 - alpha) + xa1 * alpha, ya0 * (1 - alpha) + ya1 * alpha
    ca0, ca1 = covariance(a[k0, 2], a[k0, 3], *sa_site[2:]), covariance(a[k1, 2], a[k1, 3], *sa_site[2:])
    cref = [c0 * (1 - alpha) ** 2 + c1 * alpha ** 2 for c0, c1 in zip(ca0, ca1)]
    cb = covariance(b[:, 2], b[:, 3], *sb_site[2:])
    xx, xy, yy = (cref[i] + cb[i] for i in range(3))
    det = xx * yy - xy * xy
    w = np.stack([yy / det, -xy / det, xx / det])  # the weight S^-1 (xx, xy, yy)
    p = np.zeros(4)
    for iteration in range(40):
        rho = b[:, 2] - p[0]
        th = b[:, 3] - p[1]
        s, c = np.sin(th), np.cos(th)
        rx = sb_site[0] + p[2] + rho * s - xr
        ry = sb_site[1] + p[3] + rho * c - yr
        jx = np.stack([-s, -rho * c, np.ones_like(s), np.zeros_like(s)])
        jy = np.stack([-c, rho * s, np.zeros_like(s), np.ones_like(s)])
        wjx = w[0] * jx + w[1] * jy
        wjy = w[1] * jx + w[2] * jy
        n = wjx @ jx.T + wjy @ jy.T
        g = wjx @ rx + wjy @ ry
        delta = np.linalg.solve(n, g)
        p -= delta
        if np.sqrt(np.sum(delta ** 2 * np.diag(n))) < 1e-4:
            break
    return p, np.linalg.inv(n), iteration + 1, len(rx)


def main():
    sites, cols = load(sys.argv[1], sys.argv[2])
    names = sorted(cols)
    a_name, b_name = names[0], names[1]
    best = None
    for _ in range(5):
        t0 = time.perf_counter()
        a, k0, k1, alpha, b = pair(cols[a_name], cols[b_name])
        t1 = time.perf_counter()
        p, cov, iterations, pairs = solve_flat(sites[a_name], sites[b_name], a, k0, k1, alpha, b)
        t2 = time.perf_counter()
        best = min(best or (9e9, 9e9), (t2 - t0, t2 - t1))
    sigma = np.sqrt(np.diag(cov))
    print(f"{pairs} pairs, {iterations} iterations: range {p[0]:.2f} ± {sigma[0]:.2f} m, "
          f"azimuth {np.degrees(p[1]):.5f} ± {np.degrees(sigma[1]):.5f} deg, "
          f"site {p[2]:.1f}, {p[3]:.1f} m")
    print(f"best of 5: {best[0] * 1e3:.0f} ms pairing and solve, {best[1] * 1e3:.0f} ms solve alone")


main()
