#!/usr/bin/env bash
# The HTML pages of issue 30 measured and photographed: the demo page, a 3DMatch pair page
# (3dm_kitchen_6to0_geotr), the kitchen-five map page and a `sgnet view` page are written, opened
# in headless Chromium (software WebGL) and timed: page size, the page's own ready time
# (performance.now() when it drew), Chromium's wall time from start to the DOM dump, and what
# writing the page adds to `sgnet register` on the 3DMatch pair (--html against none, best of 3).
# With --screenshots the README's PNGs (docs/pages/*.png) are taken again.
#
#   scripts/pages.sh [--screenshots]       # needs ../shared (SGNET_SHARED) and chromium
set -euo pipefail
cd "$(dirname "$0")/.."
SHARED=${SGNET_SHARED:-../shared}
BIN=${SGNET_BIN:-target/release/sgnet}
OUT=${OUT:-$(mktemp -d)}
PAIR=$SHARED/data/pairs/3dm_kitchen_6to0_geotr
CHROME=(chromium --headless --use-angle=swiftshader --enable-unsafe-swiftshader --disable-background-networking
  --disable-component-update --disable-sync --no-first-run --window-size=1000,620)
[ "$(id -u)" = 0 ] && CHROME+=(--no-sandbox)

ready() { # PAGE [HASH] → "size MB, ready at T ms (page), W s (chromium wall)"
  local prof; prof=$(mktemp -d)
  local t0 t1 dom
  t0=$(date +%s.%N)
  # no virtual time: the DOM is dumped at the load event, by which the page drew (or did not)
  dom=$("${CHROME[@]}" --user-data-dir="$prof" --dump-dom "file://$(realpath "$1")$2" 2>/dev/null)
  t1=$(date +%s.%N)
  rm -rf "$prof"
  local ms; ms=$(grep -o 'data-ready-ms="[0-9]*"' <<<"$dom" | grep -o '[0-9]*' || echo "NOT READY")
  local pts; pts=$(grep -o 'data-points="[0-9]*"' <<<"$dom" | grep -o '[0-9]*' || echo "?")
  printf '%-40s %6.2f MB  %6s points  ready at %s ms (page clock)  chromium %.2f s\n' "$(basename "$1")" \
    "$(echo "$(stat -c %s "$1") / 1000000" | bc -l)" "$pts" "$ms" "$(echo "$t1 - $t0" | bc -l)"
}

shot() { # PAGE HASH PNG
  local prof; prof=$(mktemp -d)
  "${CHROME[@]}" --user-data-dir="$prof" --virtual-time-budget=10000 --screenshot="$3" "file://$(realpath "$1")$2" 2>/dev/null
  rm -rf "$prof"
}

"$BIN" demo --out "$OUT/demo" >/dev/null
"$BIN" register "$PAIR/src_xyz.ply" "$PAIR/tgt_xyz.ply" --html "$OUT/pair.html" >/dev/null 2>&1
mkdir -p "$OUT/k5"
cp "$SHARED/data/pairs/3dm_kitchen_6to0_geotr/tgt_xyz.ply" "$OUT/k5/frag00.ply"
cp "$SHARED/data/pairs/3dm_kitchen_6to5/tgt_xyz.ply" "$OUT/k5/frag05.ply"
cp "$SHARED/data/pairs/3dm_kitchen_6to5/src_xyz.ply" "$OUT/k5/frag06.ply"
cp "$SHARED/data/pairs/3dlm_kitchen_34to21_predator/tgt_xyz.ply" "$OUT/k5/frag21.ply"
cp "$SHARED/data/pairs/3dlm_kitchen_34to21_predator/src_xyz.ply" "$OUT/k5/frag34.ply"
"$BIN" reconstruct "$OUT/k5" --out "$OUT/k5.ply" --method fpfh --html "$OUT/map.html" >/dev/null 2>&1
"$BIN" view "$PAIR/src_xyz.ply" "$PAIR/tgt_xyz.ply" --transform "$PAIR/gt.txt" --out "$OUT/view.html" 2>/dev/null
"$BIN" eval --pairs "$PAIR" assets/demo --method fpfh --html "$OUT/report" >/dev/null 2>&1

echo "pages in $OUT (chromium $(chromium --version 2>/dev/null | grep -o '[0-9.]*' | head -1))"
cp "$OUT/demo/view.html" "$OUT/demo.html"
ready "$OUT/demo.html" ""
ready "$OUT/pair.html" ""
ready "$OUT/map.html" ""
ready "$OUT/view.html" ""

# what --html adds to `sgnet register` on the 3DMatch pair: the page's own write time (timed
# inside the command), and the wall time of the command with and without --html (best of 3)
"$BIN" register "$PAIR/src_xyz.ply" "$PAIR/tgt_xyz.ply" --html "$OUT/pair.html" 2>&1 >/dev/null | grep '^page'
best() {
  local b=999
  for _ in 1 2 3; do
    local t0 t1; t0=$(date +%s.%N); "$BIN" register "$@" >/dev/null 2>&1; t1=$(date +%s.%N)
    b=$(echo "if ($t1 - $t0 < $b) $t1 - $t0 else $b" | bc -l)
  done
  echo "$b"
}
plain=$(best "$PAIR/src_xyz.ply" "$PAIR/tgt_xyz.ply")
html=$(best "$PAIR/src_xyz.ply" "$PAIR/tgt_xyz.ply" --html "$OUT/pair.html")
printf 'register on the 3DMatch pair: %.2f s, with --html %.2f s (best of 3 each)\n' "$plain" "$html"

if [ "${1:-}" = --screenshots ]; then
  mkdir -p docs/pages
  shot "$OUT/demo/view.html" "#after" "$OUT/registration.png"
  shot "$OUT/report/index.html" "" "$OUT/report.png"
  shot "$OUT/map.html" "" "$OUT/map.png"
  shot "$OUT/view.html" "" "$OUT/view.png"
  for f in registration report map view; do
    # small PNGs for the README: a 64-colour palette (Debian: apt-get install pngquant)
    pngquant --force --quality 40-80 64 --output "docs/pages/$f.png" "$OUT/$f.png"
    echo "docs/pages/$f.png $(stat -c %s "docs/pages/$f.png") bytes"
  done
fi
