#!/usr/bin/env bash
# rackfocus against pbrt-v4's own renders (../shared/data/scenes/*/pbrt-v4/, pbrt-v4 5f7a606):
# each scene file as shipped, at the reference's size and spp (from its file name), in RGB
# and in the spectral mode (--spectral).
#
#   bash docs/accuracy/pbrt-v4.sh [BINARY]   (default: a fresh target/release/rackfocus)
#
# Writes docs/accuracy/pbrt-v4/: SCENE-rackfocus.png (RGB), SCENE-spectral.png and
# SCENE-pbrt-v4.png (mapped alike), SCENE-diff.png and SCENE-spectral-diff.png (red:
# rackfocus brighter, blue: darker, full at 25%), SCENE[-spectral]-diff.json (`rackfocus
# diff --json`: a = rackfocus, b = pbrt-v4), SCENE[-spectral]-render.json and README.md,
# the table of means per channel (rackfocus / pbrt-v4) and of 12x12 blocks within 5%.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ge 1 ]; then R="$1"; else cargo build -q --release; R=target/release/rackfocus; fi
data=../shared/data/scenes
[ -d "$data" ] || { echo "pbrt-v4.sh: $data is absent" >&2; exit 2; }
out=docs/accuracy/pbrt-v4
mkdir -p "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
. docs/accuracy/compare.sh
# name, scene file, reference
scenes=(
  "coffee coffee/scene-v4.pbrt coffee/pbrt-v4/coffee-200x250-256spp.exr"
  "classroom classroom/scene-v4.pbrt classroom/pbrt-v4/classroom-256x144-256spp.exr"
  "cornell-box cornell-box/scene-v4.pbrt cornell-box/pbrt-v4/cornell-box-256x256-256spp.exr"
  "killeroo-simple killeroos/killeroo-simple.pbrt killeroos/pbrt-v4/killeroo-simple-350x350-256spp.exr"
)
for s in "${scenes[@]}"; do
  read -r name file ref <<< "$s"
  size=$(basename "$ref" .exr | sed -E 's/.*-([0-9]+)x([0-9]+)-([0-9]+)spp/\1 \2 \3/')
  read -r w h spp <<< "$size"
  for mode in rgb spectral; do
    if [ "$mode" = rgb ]; then tag=""; flag=(); png="$name-rackfocus.png"
    else tag="-spectral"; flag=(--spectral); png="$name-spectral.png"; fi
    compare_one "$out" "$name$tag" "$data/$file" "$data/$ref" "$png" "$name-pbrt-v4.png" any \
      --width "$w" --height "$h" --spp "$spp" "${flag[@]}"
  done
done
python3 - "$out" "$("$R" --version)" > "$out/README.md" <<'PY'
import sys
sys.path.insert(0, "docs/accuracy")
from means import cells
out, version = sys.argv[1], sys.argv[2]
names = ["coffee", "classroom", "cornell-box", "killeroo-simple"]
print("# rackfocus against pbrt-v4's own renders\n")
print(f"{version}, in RGB and in the spectral mode (`--spectral`), each scene file as "
      "shipped at the reference's size and spp; pbrt-v4 5f7a606 rendered the references "
      "(spectral). Written by `docs/accuracy/pbrt-v4.sh`.\n")
print("| scene | size, spp | mode | R | G | B | all | 12x12 blocks within 5% | CPU s |")
print("|---|---|---|---|---|---|---|---|---|")
for n in names:
    for mode, tag in (("RGB", ""), ("spectral", "-spectral")):
        row, r = cells(out, f"{n}{tag}", 0)
        print(f"| {n} | {r['width']}x{r['height']}, {r['spp']} | {mode} | {row} |")
print("\nMeans are rackfocus / pbrt-v4 per channel. Left rackfocus in RGB, then in the "
      "spectral mode, then pbrt-v4; then where rackfocus is brighter (red) or darker "
      "(blue), full at 25%, in RGB and spectral:\n")
for n in names:
    print(f"{n}: ![rackfocus]({n}-rackfocus.png) ![rackfocus, spectral]({n}-spectral.png) "
          f"![pbrt-v4]({n}-pbrt-v4.png) ![difference]({n}-diff.png) "
          f"![difference, spectral]({n}-spectral-diff.png)\n")
PY
cat "$out/README.md"
