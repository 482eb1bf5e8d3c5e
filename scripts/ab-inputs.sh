#!/usr/bin/env bash
# The input-feature A/B of issue 19 §4: arms that differ only in backbone.input_features, trained
# side by side for the same wall-clock time from the same start, one CPU thread each (so neither
# arm gets more of the machine), validated on the same held-out set every epoch.
#
#   scripts/ab-inputs.sh MINUTES INIT ARM=CONFIG [ARM=CONFIG ...]
#   scripts/ab-inputs.sh 65 runs/sgnet-small/best.bpk ones=sgnet-small fpfh=configs/sgnet-small-fpfh.toml
#
# INIT is a checkpoint trained on ones inputs: an arm with other inputs starts from it through the
# function-preserving input adaptation (GeoTransformer::adapt_inputs_from_ones), so every arm
# starts as the same network. Runs go to runs/ab-inputs/ARM (git-ignored); each arm's last
# validation and PIR are summarised at the end. Needs data/val20 (runs/README.md) and
# ../shared/data/train-scans.
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 3 ] || { sed -n 2,12p "$0"; exit 2; }
MINUTES=$1 INIT=$2
shift 2
SGNET=${SGNET:-target/release/sgnet}
T=${SGNET_SHARED:-../shared}/data/train-scans
[ -d "$T" ] || { echo "no $T: the training scans of ../shared" >&2; exit 1; }
[ -d data/val20 ] || { echo "no data/val20: build it as runs/README.md says" >&2; exit 1; }
HELD='kitti00_000005|ethasl_apartment_cloud_1|pcl_pairwise_capture0005|scannet_scene0000_00|opencalib_l2l_0003_top'
# shellcheck disable=SC2046
SCANS=$(ls "$T"/*.ply | grep -v -E "$HELD")
pids=()
for arm in "$@"; do
  name=${arm%%=*} config=${arm#*=}
  out=runs/ab-inputs/$name
  rm -rf "$out" && mkdir -p "$out"
  # shellcheck disable=SC2086
  RAYON_NUM_THREADS=1 timeout --signal=INT "${MINUTES}m" nice -n 10 "$SGNET" train --config "$config" \
    --init "$INIT" --self-pairs $SCANS assets/train-scans --self-rotation 180 --augment-rotation 0 \
    --epoch-len 100 --val data/val20 --lr 5e-4 --decay-every 5 --max-iters 100000 --workers 1 \
    --seed 7361 --out "$out" >"$out/stdout.txt" 2>&1 &
  pids+=($!)
done
for p in "${pids[@]}"; do wait "$p" || true; done
for arm in "$@"; do
  name=${arm%%=*}
  python3 - "runs/ab-inputs/$name" "$name" <<'EOF'
import json, sys
d, name = sys.argv[1], sys.argv[2]
steps = [json.loads(l) for l in open(f"{d}/log.jsonl")]
vals = [json.loads(l) for l in open(f"{d}/val.jsonl")] if __import__("os").path.exists(f"{d}/val.jsonl") else []
last = steps[-200:]
pir = sum(s["pir"] for s in last) / max(len(last), 1)
loss = sum(s["loss"] for s in last) / max(len(last), 1)
rr = [round(v["validation"]["registration_recall"], 3) for v in vals]
print(f"{name}: {len(steps)} steps, mean of the last {len(last)}: loss {loss:.3f} PIR {pir:.3f}; val RR by epoch {rr}")
EOF
done
