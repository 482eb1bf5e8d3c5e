#!/usr/bin/env bash
# Data-parallel replicas in a real run (issue 19 §3), back to back on one machine: the same
# training pairs (self-pairs of assets/train-scans, in step order) with one replica, two replicas
# of one pair each, and two replicas sharing P pairs per step longest first. Prints the pairs/s
# of each and its ratio to one replica. Checkpoints go to a temporary folder.
#
#   scripts/replicas-real-run.sh [CONFIG] [PAIRS] [P]     # defaults: sgnet-small 48 4
set -euo pipefail
cd "$(dirname "$0")/.."
CONFIG=${1:-sgnet-small} PAIRS=${2:-48} P=${3:-4}
SGNET=${SGNET:-target/release/sgnet}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
run() {
  local name=$1
  shift
  local t0 t1
  t0=$(date +%s.%N)
  "$SGNET" train --config "$CONFIG" --self-pairs assets/train-scans --self-rotation 60 --augment-rotation 0 \
    --epoch-len 1000 --max-iters "$PAIRS" --workers 2 --seed 7361 --out "$TMP/$name" "$@" >"$TMP/$name.txt" 2>&1
  t1=$(date +%s.%N)
  python3 -c "import sys; print(f'{sys.argv[1]:<28} {float(sys.argv[3]) - float(sys.argv[2]):7.1f} s  {int(sys.argv[4]) / (float(sys.argv[3]) - float(sys.argv[2])):.3f} pairs/s')" \
    "$name" "$t0" "$t1" "$PAIRS" | tee -a "$TMP/rates"
}
echo "$CONFIG, $PAIRS pairs of self-pairs of assets/train-scans, $(nproc) cores"
run one-replica --replicas 1
run two-replicas --replicas 2
run "two-replicas-$P-per-step" --replicas 2 --pairs-per-step "$P"
python3 - "$TMP/rates" <<'PY'
import sys
rows = [l.split() for l in open(sys.argv[1])]
base = float(rows[0][3])
for r in rows[1:]:
    print(f"{r[0]}: {float(r[3]) / base:.2f}x one replica")
PY
