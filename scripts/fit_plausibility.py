#!/usr/bin/env python3
"""Fits the plausibility model of the reported confidence (crates/sgnet/src/verify.rs,
`PLAUSIBILITY`, issue 28 §3) and checks it on registrations it did not see.

    P(correct) = sigmoid(w0 + w1 ln c + w2 rho + w3 min(t, 6))

c: the reported confidence before the plausibility (flat-discounted), rho: the inlier RMSE over
tau, t: the overlap's thickness in voxels, all from the "verification" of each row of
`sgnet eval --json --method auto --rotate 0,90,180` (run with the plausibility off, i.e. a binary
before it, or read c back as reported / ramp(p)). Correct = the row's `success`.

    scripts/fit_plausibility.py --fit dev.json held.json --check fresh.json fresh2.json

prints the weights and, for each set, the correct and wrong poses reported `ok` now and with the
reported confidence multiplied by ramp(P, lo, hi) for a few ramps (threshold 0.2). Needs numpy and
scipy.
"""

import argparse
import json

import numpy as np
from scipy.optimize import minimize

THICKNESS_CAP = 6.0
THRESHOLD = 0.2


def rows(paths):
    feats, right, conf, ok = [], [], [], []
    for path in paths:
        with open(path) as f:
            d = json.load(f)
        for rot in d["rotation"]:
            for p in rot["pairs"]:
                v = p.get("verification")
                if not v or not v.get("tau") or v.get("fitness") is None:
                    continue
                c = p["confidence"]
                feats.append([np.log(max(c, 1e-3)), v["inlier_rmse"] / v["tau"],
                              min(v["overlap_thickness"] or 0.0, THICKNESS_CAP)])
                right.append(1.0 if p["success"] else 0.0)
                conf.append(c)
                ok.append(p["status"] == "ok")
    return np.array(feats), np.array(right), np.array(conf), np.array(ok)


def fit(x, y):
    def nll(w):
        z = x @ w[1:] + w[0]
        # a light ridge keeps the weights finite where the classes separate
        return np.sum(np.logaddexp(0.0, z) - y * z) + 0.01 * np.sum(w[1:] ** 2)

    return minimize(nll, np.zeros(x.shape[1] + 1), method="BFGS").x


def report(name, w, x, y, conf, ok):
    p = 1.0 / (1.0 + np.exp(-(x @ w[1:] + w[0])))
    right = y == 1.0
    print(f"{name}: {len(y)} registrations; now {np.sum(ok & right)} correct and "
          f"{np.sum(ok & ~right)} wrong poses reported ok")
    for lo, hi in [(0.3, 0.65), (0.3, 0.7), (0.4, 0.8), (0.5, 0.9)]:
        kept = ok & (conf * np.clip((p - lo) / (hi - lo), 0.0, 1.0) >= THRESHOLD)
        print(f"  ramp({lo}, {hi}): {np.sum(kept & right)} correct, {np.sum(kept & ~right)} wrong ok")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fit", nargs="+", required=True, help="eval JSONs to fit on")
    ap.add_argument("--check", nargs="*", default=[], help="eval JSONs to check on")
    a = ap.parse_args()
    x, y, conf, ok = rows(a.fit)
    w = fit(x, y)
    print("PLAUSIBILITY = [" + ", ".join(f"{v:.3f}" for v in w) + "]  # w0, ln c, rho, min(t, 6)")
    report("fit", w, x, y, conf, ok)
    if a.check:
        report("check", w, *rows(a.check))


if __name__ == "__main__":
    main()
