#!/usr/bin/env bash
# The held-in validation set of issue 31 (≥ 60 pairs, reported per part by `sgnet train --val`):
#   self/    40 self-pairs of the 29 held-in training scans, any rotation (new crops, own seed)
#   pseudo/  the verified pseudo pairs of those scans (real multi-view pairs; `sgnet pseudo-pairs`)
#   rooms/   20 procedural rooms at any rotation (other seeds than training's on-the-fly rooms)
# Never the six shared test pairs, never the five held-out scans (HELD, as in runs/README stage 2).
# Usage: scripts/make_val_heldin.sh [OUT=data/val-heldin] [SGNET=target/release/sgnet]
# Then:  sgnet train ... --val OUT/self OUT/pseudo OUT/rooms data/val20 --val-best self,pseudo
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
"$SGNET" pseudo-pairs "${SCANS[@]}" --out "$OUT/pseudo" --scale-to sgnet-small
"$SGNET" synth --kind indoor --num 20 --seed 6163 --rotation 180 --min-overlap 0.3 --out "$OUT/rooms"
for p in self pseudo rooms; do
  echo "$p: $(find "$OUT/$p" -name gt.txt | wc -l) pairs"
done
