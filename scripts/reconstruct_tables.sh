#!/usr/bin/env bash
# The README's reconstruction tables (issue 32), for one or more sgnet binaries back to back on
# the same scans (old and new, for the time ratio):
#   the five 7-scenes-redkitchen fragments of ../shared/data/pairs (0, 5, 6, 21, 34) with the
#   benchmark's poses chained from gt.log (`sgnet eval --reconstruct DIR --method fpfh|auto`), and
#   `sgnet synth --sequence 20 --kind indoor --seed S` for S in SEEDS (default 1 2 3 5), fpfh.
#
#   scripts/reconstruct_tables.sh target/release/sgnet [/tmp/sgnet-old ...]
#   METHODS="fpfh" SEEDS="2 5" scripts/reconstruct_tables.sh BIN...
#
# One line per binary and set: per-scan RRE/RTE (kitchen) or placed/ATE/worst rotation/wrong
# edges kept (sequences), the scans resting on one unchecked edge, and the run's time.
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 1 ] || { sed -n 2,12p "$0"; exit 2; }
S=${SGNET_SHARED:-../shared}/data
W=${WORK:-$(mktemp -d)}
METHODS=${METHODS:-fpfh auto}
SEEDS=${SEEDS:-1 2 3 5}
mkdir -p "$W/kitchen"
P=$S/pairs
cp "$P/3dm_kitchen_6to0_geotr/tgt_xyz.ply" "$W/kitchen/frag00.ply"
cp "$P/3dm_kitchen_6to5/tgt_xyz.ply" "$W/kitchen/frag05.ply"
cp "$P/3dm_kitchen_6to5/src_xyz.ply" "$W/kitchen/frag06.ply"
cp "$P/3dlm_kitchen_34to21_predator/tgt_xyz.ply" "$W/kitchen/frag21.ply"
cp "$P/3dlm_kitchen_34to21_predator/src_xyz.ply" "$W/kitchen/frag34.ply"
python3 - "$S/3DMatch/metadata/benchmarks" "$W/kitchen/poses.log" <<'PY'
import sys
rel = {}
for b in ["3DMatch", "3DLoMatch"]:
    lines = open(f"{sys.argv[1]}/{b}/7-scenes-redkitchen/gt.log").read().split("\n")
    for i in range(0, len(lines) - 4, 5):
        h = lines[i].split()
        if len(h) < 3:
            continue
        rel[(int(h[0]), int(h[1]))] = [[float(x) for x in lines[i + r].split()] for r in range(1, 5)]
mul = lambda a, b: [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]
eye = [[float(i == j) for j in range(4)] for i in range(4)]
x5 = rel[(0, 5)]
poses = [eye, x5, rel[(0, 6)], mul(x5, rel[(5, 21)]), rel[(0, 34)]]
with open(sys.argv[2], "w") as f:
    for k, p in enumerate(poses):
        f.write(f"{k} {k} 5\n" + "\n".join(" ".join(f"{v:.9f}" for v in row) for row in p) + "\n")
PY
for seed in $SEEDS; do
  [ -d "$W/seq$seed" ] || "$1" synth --sequence 20 --kind indoor --seed "$seed" --out "$W/seq$seed" >/dev/null
done
cat > "$W/summary.py" <<'PY'
import json, sys
v = json.load(open(sys.argv[1]))
e, t, kind = v["evaluation"], v["timings"], sys.argv[2]
weak = [s["index"] for s in v["scans"] if s.get("support", {}).get("support") == "bridge_only"]
if kind == "kitchen":
    cell = lambda s: "-" if s["rre_deg"] is None else "%.2f° / %.3f m" % (s["rre_deg"], s["rte"])
    cells = " | ".join(cell(s) for s in e["scans"][1:])
    print("| %s | %.1f s (%.1f s) | bridge-only %s" % (cells, t["total"], t["scan_to_map"], weak))
else:
    print("| %d | %.3f m | %.2f° | %d | %.1f s | bridge-only %s" % (
        e["placed"], e["ate_rmse"], e["max_rre_deg"], e["edges"]["kept_false"], t["total"], weak))
PY
summary() { python3 "$W/summary.py" "$1" "$2"; }
for bin in "$@"; do
  for m in $METHODS; do
    nice "$bin" eval --reconstruct "$W/kitchen" --method "$m" --json > "$W/kitchen-$m.json"
    echo "$bin kitchen $m $(summary "$W/kitchen-$m.json" kitchen)"
  done
  for seed in $SEEDS; do
    nice "$bin" eval --reconstruct "$W/seq$seed" --method fpfh --json > "$W/seq$seed.json"
    echo "$bin seed $seed $(summary "$W/seq$seed.json" seq)"
  done
done
