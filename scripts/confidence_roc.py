#!/usr/bin/env python3
"""How well the reported confidence separates right from wrong poses (issue 28 §3).

    python scripts/confidence_roc.py RESULT.json... [--threshold 0.2]

Each RESULT.json is the output of `sgnet eval --json --pairs ...` (one method, or the first of
several; with `--rotate` every angle's rows and the non-overlapping pairs count). Prints per file
and pooled: registrations, right poses (by the ground truth), wrong poses reported `ok`, right
poses reported `failed`, the AUROC of the confidence, and TPR / FPR at a few thresholds. No
dependencies beyond the standard library.
"""
import argparse
import json
import os


def registrations(path):
    d = json.load(open(path))
    blocks = d if isinstance(d, list) else [d]
    out = []
    for b in blocks[:1]:
        if "methods" in b:
            b = b["methods"][0]
        if "rotation" in b:
            for row in b["rotation"]:
                out += row["pairs"]
            out += b.get("non_overlapping", [])
        else:
            out += b["pairs"]
    return [r for r in out if r.get("confidence") is not None]


def auroc(pos, neg):
    if not pos or not neg:
        return float("nan")
    return sum((p > n) + 0.5 * (p == n) for p in pos for n in neg) / (len(pos) * len(neg))


def report(name, rows, thresholds):
    pos = [r["confidence"] for r in rows if r["success"]]
    neg = [r["confidence"] for r in rows if not r["success"]]
    wrong_ok = sum(r["status"] == "ok" and not r["success"] for r in rows)
    right_failed = sum(r["status"] != "ok" and r["success"] for r in rows)
    rates = "  ".join(
        f"@{t:.2f} TPR {sum(c >= t for c in pos) / max(len(pos), 1):.2f} FPR {sum(c >= t for c in neg) / max(len(neg), 1):.2f}"
        for t in thresholds
    )
    print(f"{name:38s} {len(rows):4d} registrations, {len(pos):4d} right, wrong ok {wrong_ok:3d}, "
          f"right failed {right_failed:3d}, AUROC {auroc(pos, neg):.3f}  {rates}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="+")
    ap.add_argument("--threshold", type=float, default=0.2, help="the threshold in use (sgnet's min_confidence)")
    a = ap.parse_args()
    thresholds = sorted({0.1, a.threshold, 0.3, 0.5})
    pooled = []
    for f in a.results:
        rows = registrations(f)
        pooled += rows
        report(os.path.basename(f), rows, thresholds)
    if len(a.results) > 1:
        report("pooled", pooled, thresholds)


if __name__ == "__main__":
    main()
