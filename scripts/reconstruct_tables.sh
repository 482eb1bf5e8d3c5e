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
import sys, numpy as np
rel = {}
for b in ["3DMatch", "3DLoMatch"]:
    lines = open(f"{sys.argv[1]}/{b}/7-scenes-redkitchen/gt.log").read().split("\n")
    for i in range(0, len(lines) - 4, 5):
        h = lines[i].split()
        if len(h) < 3:
            continue
        rel[(int(h[0]), int(h[1]))] = np.array([[float(x) for x in lines[i + r].split()] for r in range(1, 5)])
x5 = rel[(0, 5)]
poses = [np.eye(4), x5, rel[(0, 6)], x5 @ rel[(5, 21)], rel[(0, 34)]]
with open(sys.argv[2], "w") as f:
    for k, p in enumerate(poses):
        f.write(f"{k} {k} 5\n" + "\n".join(" ".join(f"{v:.9f}" for v in row) for row in p) + "\n")
PY
for seed in $SEEDS; do
  [ -d "$W/seq$seed" ] || "$1" synth --sequence 20 --kind indoor --seed "$seed" --out "$W/seq$seed" >/dev/null
done
summary() {
  python3 -c '
import json, sys
v = json.load(open(sys.argv[1])); e = v["evaluation"]; kind = sys.argv[2]
weak = [s["index"] for s in v["scans"] if s.get("support", {}).get("support") == "bridge_only"]
t = v["timings"]
if kind == "kitchen":
    cells = " | ".join("-" if s["rre_deg"] is None else f"{s[\"rre_deg\"]:.2f}° / {s[\"rte\"]:.3f} m" for s in e["scans"][1:])
    print(f"| {cells} | {t[\"total\"]:.1f} s ({t[\"scan_to_map\"]:.1f} s) | weak {weak}")
else:
    print(f"| {e[\"placed\"]} | {e[\"ate_rmse\"]:.3f} m | {e[\"max_rre_deg\"]:.2f}° | {e[\"edges\"][\"kept_false\"]} | {t[\"total\"]:.1f} s | weak {weak}")
' "$1" "$2"
}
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
