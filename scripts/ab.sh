#!/usr/bin/env bash
# Equal wall-clock A/B arms of issue 19 §4: arms trained side by side for the same time from the
# same start, one CPU thread each (so neither gets more of the machine), validated on the same
# held-out set (data/val20, the network alone) every epoch.
#
#   scripts/ab.sh MINUTES START ARM=CONFIG[:EXTRA-FLAGS] [ARM=CONFIG[:EXTRA-FLAGS] ...]
#   scripts/ab.sh 65 runs/sgnet-small/best.bpk ones=sgnet-small fpfh=configs/sgnet-small-fpfh.toml
#   AUGMENT_ROTATION=180 scripts/ab.sh 75 runs/sgnet-small self=sgnet-small \
#       "pseudo=sgnet-small:--data data/pseudo --mix 3,1"
#
# START is a checkpoint (every arm starts from it with --init; an arm with inputs other than ones
# goes through the function-preserving input adaptation, GeoTransformer::adapt_inputs_from_ones)
# or a run folder (copied into every arm, which continues it with --resume: the same weights,
# Adam moments and schedule). Every arm trains on the self-pairs of the 29 held-in shared scans
# plus assets/train-scans at relative rotations up to 180°; EXTRA-FLAGS are what one arm adds;
# AUGMENT_ROTATION (default 0), LR (the base rate, default 5e-4), EPOCH_LEN (default 100),
# DECAY_EVERY (epochs, default 5), VAL (the validation parts, default data/val20) and VAL_BEST
# (the parts deciding best.bpk, default all) apply to every arm.
# Runs go to runs/ab/ARM (git-ignored); each arm's steps, PIR, loss and validations after the
# start are summarised at the end. Needs data/val20 (runs/README.md) and ../shared/data/train-scans.
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 3 ] || { sed -n 2,17p "$0"; exit 2; }
MINUTES=$1 START=$2
shift 2
SGNET=${SGNET:-target/release/sgnet}
T=${SGNET_SHARED:-../shared}/data/train-scans
[ -d "$T" ] || { echo "no $T: the training scans of ../shared" >&2; exit 1; }
read -r -a VAL_PARTS <<<"${VAL:-data/val20}"
for v in "${VAL_PARTS[@]}"; do
  [ -d "$v" ] || { echo "no $v: build it as runs/README.md says" >&2; exit 1; }
done
BEST=()
[ -n "${VAL_BEST:-}" ] && BEST=(--val-best "$VAL_BEST")
[ -e "$START" ] || { echo "no $START" >&2; exit 1; }
HELD='kitti00_000005|ethasl_apartment_cloud_1|pcl_pairwise_capture0005|scannet_scene0000_00|opencalib_l2l_0003_top'
SCANS=$(ls "$T"/*.ply | grep -v -E "$HELD")
pids=()
for arm in "$@"; do
  name=${arm%%=*} rest=${arm#*=}
  config=${rest%%:*} extra=""
  [ "$rest" != "$config" ] && extra=${rest#*:}
  out=runs/ab/$name
  rm -rf "$out" && mkdir -p "$(dirname "$out")"
  if [ -d "$START" ]; then cp -r "$START" "$out" && from=(--resume); else mkdir -p "$out" && from=(--init "$START"); fi
  rm -f "$out/stdout.txt"
  # shellcheck disable=SC2086
  RAYON_NUM_THREADS=1 timeout --signal=INT "${MINUTES}m" nice -n 10 "$SGNET" train --config "$config" \
    "${from[@]}" --self-pairs $SCANS assets/train-scans --self-rotation 180 \
    --augment-rotation "${AUGMENT_ROTATION:-0}" --epoch-len "${EPOCH_LEN:-100}" --val "${VAL_PARTS[@]}" "${BEST[@]}" \
    --lr "${LR:-5e-4}" --decay-every "${DECAY_EVERY:-5}" \
    --max-iters 100000 --workers 1 --seed 7361 --out "$out" $extra >"$out/stdout.txt" 2>&1 &
  pids+=($!)
  echo "$name: $out ($config${extra:+, $extra})"
done
for p in "${pids[@]}"; do wait "$p" || true; done
for arm in "$@"; do
  name=${arm%%=*}
  python3 - "runs/ab/$name" "$name" "$START" <<'PY'
import json, os, sys
d, name, start = sys.argv[1:]
state = os.path.join(start, "state.json")
first = json.load(open(state))["iter"] if os.path.isdir(start) else 0
# the last entry per step: a run stopped between checkpoints logged steps it redid on resume
def after_start(path):
    # step lines only (the epochs' health lines carry no loss)
    rows = {r["iter"]: r for r in map(json.loads, open(path)) if "health" not in r} if os.path.exists(path) else {}
    return [rows[i] for i in sorted(rows) if i > first]
steps, vals = after_start(f"{d}/log.jsonl"), after_start(f"{d}/val.jsonl")
last = steps[-200:]
pir = sum(s["pir"] for s in last) / max(len(last), 1)
loss = sum(s["loss"] for s in last) / max(len(last), 1)
rr = [round(v["validation"]["registration_recall"], 3) for v in vals]
print(f"{name}: {len(steps)} steps after step {first}, mean of the last {len(last)}: loss {loss:.3f} "
      f"PIR {pir:.3f}; val RR by epoch {rr}")
PY
done
