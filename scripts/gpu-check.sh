#!/usr/bin/env bash
# The prepared GPU run (issue 14), in two halves:
#
#   scripts/gpu-check.sh prepare     here: a stripped, xz-compressed `--features wgpu` binary and the Vulkan
#                                    loader debs, in .gpu/ (git-ignored; carry it)
#   scripts/gpu-check.sh device [MINUTES]
#                                    on the GPU machine, from the checkout's root: inference
#                                    benches (GEO 3dmatch, paper-width sgnet-3dmatch), training
#                                    benches (1 replica; every GPU when there are several), a flex
#                                    baseline of the same, and MINUTES (default 2) of the bundled
#                                    model's training recipe. JSON, logs and the checkpoint go to
#                                    $OUT (default gpu-out/).
#
# With the device tool: run(command="bash scripts/gpu-check.sh device 2", carry=[".gpu"],
# timeout_s=600). Everything the device half needs travels in .gpu/ and the tracked tree.
set -euo pipefail
cd "$(dirname "$0")/.."
G=.gpu

prepare() {
  mkdir -p "$G/debs"
  grep -qx '/.gpu/' .git/info/exclude 2>/dev/null || echo '/.gpu/' >>.git/info/exclude
  # no debug info: a stripped binary that fits the device's 64 MiB transfer
  CARGO_PROFILE_RELEASE_DEBUG=false cargo build --release -p sgnet-cli --features wgpu
  local target=${CARGO_TARGET_DIR:-target}
  # stripped it is ~96 MB, over the transfer limit; xz brings it to ~18 MB
  strip -o "$G/sgnet" "$target/release/sgnet"
  xz -T0 -f "$G/sgnet"
  # the Vulkan loader and EGL/GL vendor libraries (the device's driver is NVIDIA's; the loader is not there)
  local o='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64'
  mkdir -p /tmp/amd64/partial
  # shellcheck disable=SC2086
  apt-get $o update >/dev/null
  # shellcheck disable=SC2086
  (cd "$G/debs" && apt-get $o download libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2 >/dev/null)
  du -sh "$G"
  echo "ready: run 'bash scripts/gpu-check.sh device 2' on the device with carry [\".gpu\"]"
}

device() {
  local minutes=${1:-2}
  local out=${OUT:-gpu-out}
  mkdir -p "$out"
  for f in "$G"/debs/*.deb; do dpkg -x "$f" /; done
  ldconfig
  local icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
  if ! ls /usr/share/vulkan/icd.d/*nvidia* /etc/vulkan/icd.d/*nvidia* >/dev/null 2>&1 && [ -f $icd ]; then
    export VK_DRIVER_FILES=$icd
  fi
  mkdir -p /tmp/sgnet-bin
  xz -dc "$G/sgnet.xz" >/tmp/sgnet-bin/sgnet 2>/dev/null ||
    python3 -c 'import lzma, shutil, sys; shutil.copyfileobj(lzma.open(sys.argv[1]), open(sys.argv[2], "wb"))' \
      "$G/sgnet.xz" /tmp/sgnet-bin/sgnet
  chmod +x /tmp/sgnet-bin/sgnet
  export SGNET_ASSETS=$PWD/assets XDG_RUNTIME_DIR=/tmp PATH=/tmp/sgnet-bin:$PATH
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee -a "$out/log.txt" || true
  local gpus
  gpus=$(nvidia-smi -L 2>/dev/null | wc -l)
  run() { # name, command...: its JSON line, tagged with the name, to results.jsonl; the rest to the log
    local name=$1 json
    shift
    echo "== $name: $*" | tee -a "$out/log.txt"
    if json=$(timeout 150 "$@" 2>>"$out/log.txt"); then
      echo "{\"check\": \"$name\", \"result\": $json}" | tee -a "$out/results.jsonl"
    else
      echo "$name failed (exit $?)" | tee -a "$out/log.txt"
    fi
  }
  run infer_geo_3dmatch sgnet bench --backend wgpu --config 3dmatch --runs 5 --json
  run infer_sgnet_3dmatch sgnet bench --backend wgpu --config sgnet-3dmatch --runs 5 --json
  run train_geo_3dmatch sgnet bench train --backend wgpu --config 3dmatch --runs 3 --json
  if [ "$gpus" -gt 1 ]; then
    run train_geo_3dmatch_replicas sgnet bench train --backend wgpu --config 3dmatch --runs 3 --replicas "$gpus" --json
  fi
  run train_geo_3dmatch_flex sgnet bench train --config 3dmatch --runs 1 --json
  run infer_geo_3dmatch_flex sgnet bench --config 3dmatch --runs 1 --json
  # the bundled model's recipe (assets/weights/MODEL_CARD.md) on the scans that travel
  echo "== training: $minutes min" | tee -a "$out/log.txt"
  timeout $((minutes * 60)) sgnet train --config sgnet-small --init assets/weights/sgnet-small.safetensors \
    --self-pairs assets/train-scans --self-rotation 60 --augment-rotation 0 --epoch-len 100 --lr 1e-3 \
    --decay-every 5 --seed 7360 --max-iters 100000 --backend wgpu --out "$out/run" >>"$out/log.txt" 2>&1 || true
  # at most 8 files come back: results.jsonl, log.txt, the run's log and its last checkpoint
  cp "$out/run/log.jsonl" "$out/train-log.jsonl" 2>/dev/null || true
  cp "$out/run/model.bpk" "$out/train-model.bpk" 2>/dev/null || true
  rm -rf "$out/run"
  tail -n 3 "$out/train-log.jsonl" 2>/dev/null || echo "no training step finished"
}

case "${1:-}" in
  prepare) prepare ;;
  device) shift; device "$@" ;;
  *) echo "usage: $0 prepare | device [MINUTES]" >&2; exit 2 ;;
esac
