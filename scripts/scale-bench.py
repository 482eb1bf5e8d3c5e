#!/usr/bin/env python3
"""Issue 29's scale benchmark: the same 24 pairs through `sgnet.distributed.register_pairs` on one
worker and on two (one thread each, Rust pool one thread wide), and through the serial in-process
`sgnet.Registrar` (its Rust pool on every core), back to back in one run. Prints the table, the
machine's load average beside it, and whether the Dask rows equal the serial ones.

The pairs: the six shared pairs (../shared/data/pairs) with each source turned about its centroid
by 0°, 90°, 180° and one more seeded random angle, about a seeded random axis; the turned sources
are written as .npy files so that the workers read them, as a batch reads its files.

    python scripts/scale-bench.py [--method auto|fpfh|sgnet] [--workers 2] [--json out.json]

Targets (2-core CPU): 2 workers ≥ 1.8× the pairs/s of 1 worker, and ≥ 0.9× the in-process rate.
Each run is warmed up first (the model loaded on every worker and in-process) so that the rates
compare steady states; a quiet machine is needed for the ratios to mean anything.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

import sgnet
from sgnet.distributed import local_cluster, register_pairs

ROOT = pathlib.Path(__file__).resolve().parents[1]


def rotation(axis: np.ndarray, deg: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


def make_pairs(shared: pathlib.Path, out: pathlib.Path, seed: int) -> list:
    rng = np.random.default_rng(seed)
    pairs = []
    for d in sorted(p for p in (shared / "data/pairs").iterdir() if (p / "gt.txt").exists()):
        tgt = next(d / n for n in ("ref.npy", "tgt_xyz.ply") if (d / n).exists())
        src_file = next(d / n for n in ("src.npy", "src_xyz.ply") if (d / n).exists())
        src = sgnet.read_cloud(src_file)
        c = src.mean(axis=0)
        for deg in (0.0, 90.0, 180.0, float(rng.uniform(0, 180))):
            r = rotation(rng.normal(size=3), deg)
            path = out / f"{d.name}_{deg:.0f}.npy"
            np.save(path, ((src - c) @ r.T + c).astype(np.float32))
            pairs.append((str(path), str(tgt)))
    return pairs


def warm(client, reg) -> None:
    """The model loaded on every worker before the clock starts (a batch pays it once per worker)."""
    client.run(lambda: reg._native() and None)


def dask_run(pairs, n_workers: int, reg) -> tuple:
    from distributed import Client

    cluster = local_cluster(n_workers)
    client = Client(cluster)
    try:
        client.wait_for_workers(n_workers)
        warm(client, reg)
        t = time.perf_counter()
        table = register_pairs(pairs, client, registrar=reg)
        wall = time.perf_counter() - t
        # each worker's peak resident memory (KiB on Linux): Python, Dask, the model, a registration
        rss = max(client.run(lambda: __import__("resource").getrusage(0).ru_maxrss).values()) / 1024
    finally:
        client.close()
        cluster.close()
    return table, wall, rss


def serial_run(pairs, reg) -> tuple:
    reg._native()
    rows = []
    t = time.perf_counter()
    for s, g in pairs:
        r = reg.register(sgnet.read_cloud(s), sgnet.read_cloud(g))
        rows.append({"status": r.status, "transform": r.transform, "method": r.method})
    return rows, time.perf_counter() - t


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--method", default="auto", choices=["auto", "sgnet", "fpfh"])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=29)
    p.add_argument("--shared", default=os.environ.get("SGNET_SHARED", str(ROOT.parent / "shared")))
    p.add_argument("--json", help="also write the numbers here")
    a = p.parse_args()
    reg = sgnet.Registrar(method=a.method)
    with tempfile.TemporaryDirectory() as tmp:
        pairs = make_pairs(pathlib.Path(a.shared), pathlib.Path(tmp), a.seed)
        load0 = os.getloadavg()
        one, t1, rss1 = dask_run(pairs, 1, reg)
        many, tn, rssn = dask_run(pairs, a.workers, reg)
        rows, ts = serial_run(pairs, reg)
        load1 = os.getloadavg()
    n = len(pairs)
    rate = {"1 worker": n / t1, f"{a.workers} workers": n / tn, "in-process": n / ts}
    diff = max(
        float(np.abs(np.asarray(d["transform"]) - s["transform"]).max()) if d["transform"] is not None else np.inf
        for t in (one, many)
        for d, s in zip(t.to_dict("records"), rows)
    )
    same_status = all(list(t["status"]) == [r["status"] for r in rows] for t in (one, many))
    cores = os.cpu_count()
    print(f"{n} pairs, method {a.method}, {cores} cores; load average {load0[0]:.2f} before, {load1[0]:.2f} after")
    print(f"{'run':<14}{'wall (s)':>10}{'pairs/s':>10}{'× 1 worker':>12}{'× in-process':>14}")
    for (k, v), wall in zip(rate.items(), (t1, tn, ts)):
        print(f"{k:<14}{wall:>10.1f}{v:>10.3f}{v / rate['1 worker']:>12.2f}{v / rate['in-process']:>14.2f}")
    scaling = rate[f"{a.workers} workers"] / rate["1 worker"]
    overhead = rate[f"{a.workers} workers"] / rate["in-process"]
    print(f"statuses {[r['status'] for r in rows].count('ok')}/{n} ok; Dask rows equal the serial ones: "
          f"{same_status and diff < 1e-6} (max |Δ transform| {diff:.2e}, same statuses {same_status})")
    print(f"targets: {a.workers} workers ≥ 1.8× 1 worker: {scaling:.2f} ({'met' if scaling >= 1.8 else 'not met'}); "
          f"≥ 0.9× in-process: {overhead:.2f} ({'met' if overhead >= 0.9 else 'not met'})")
    per_pair = tn * a.workers / n
    print(f"per pair on one single-threaded worker: {per_pair:.2f} s (from the {a.workers}-worker run); "
          f"peak RSS of a worker {max(rss1, rssn):.0f} MiB")
    # the 3DMatch / 3DLoMatch fragments among them: the per-pair time a benchmark plan starts from
    frag = [r["time_s"] for r in many.to_dict("records") if os.path.basename(r["src"]).startswith("3d")]
    if frag:
        print(f"3DMatch/3DLoMatch fragment pairs: {np.mean(frag):.2f} s each on a single-threaded worker "
              f"({len(frag)} pairs)")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps({
            "pairs": n, "method": a.method, "cores": cores, "load_before": load0, "load_after": load1,
            "wall_s": {"1 worker": t1, f"{a.workers} workers": tn, "in-process": ts}, "pairs_per_s": rate,
            "scaling": scaling, "vs_in_process": overhead, "max_transform_diff": diff, "same_status": same_status,
            "per_pair_s": per_pair, "fragment_pair_s": float(np.mean(frag)) if frag else None, "worker_peak_rss_mib": max(rss1, rssn),
        }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
