#!/usr/bin/env bash
# The held-in validation set of issue 31 (≥ 60 pairs, reported per part by `sgnet train --val`):
#   self/    40 self-pairs of the 29 held-in training scans, any rotation (new crops, own seed)
#   selflow/ 30 self-pairs of the same scans at 20–50 % overlap (both directions, within 2 v₀),
#            crop centres 0.7–1.3 radii apart, views of like size: the part that resolves
#   pseudo/  the verified pseudo pairs of those scans (real multi-view pairs; `sgnet pseudo-pairs`)
#   rooms/   20 procedural rooms at any rotation (other seeds than training's on-the-fly rooms)
# Never the six shared test pairs, never the five held-out scans (HELD, as in runs/README stage 2).
# Usage: scripts/make_val_heldin.sh [OUT=data/val-heldin] [SGNET=target/release/sgnet]
# Then:  sgnet train ... --val OUT/selflow OUT/self OUT/pseudo OUT/rooms data/val20 \
#            --val-best selflow,self,pseudo
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-data/val-heldin}
SGNET=${2:-target/release/sgnet}
T=${SGNET_SHARED:-../shared}/data/train-scans
HELD='kitti00_000005|ethasl_apartment_cloud_1|pcl_pairwise_capture0005|scannet_scene0000_00|opencalib_l2l_0003_top'
mapfile -t SCANS < <(ls "$T"/*.ply | grep -v -E "$HELD")
[ "${#SCANS[@]}" -gt 0 ] || { echo "no training scans under $T" >&2; exit 1; }
rm -rf "$OUT"
"$SGNET" synth --kind self --scans "${SCANS[@]}" --config small --num 40 --seed 6161 --rotation 180 --out "$OUT/self"
"$SGNET" synth --kind self --scans "${SCANS[@]}" --config small --num 30 --seed 6165 --rotation 180 \
  --separation 0.7 1.3 --min-overlap 0.2 --max-overlap 0.5 --out "$OUT/selflow"
"$SGNET" pseudo-pairs "${SCANS[@]}" --out "$OUT/pseudo" --scale-to sgnet-small
"$SGNET" synth --kind indoor --num 20 --seed 6163 --rotation 180 --min-overlap 0.3 --out "$OUT/rooms"
for p in self selflow pseudo rooms; do
  echo "$p: $(find "$OUT/$p" -name gt.txt | wc -l) pairs"
done
