#!/usr/bin/env bash
# rackfocus's motion blur against pbrt-v4's: pbrt-v4-scenes' killeroo-moving
# (../shared/data/scenes/killeroos/killeroo-moving.pbrt: two killeroos moving under
# ActiveTransform) at 256x256, and scenes/moving-camera.pbrt (a camera sliding and turning
# over part of the interval, past a ball that rises and turns) at 96x72, and that scene
# mirrored (`Scale -1 1 1` first: pbrt-v4 drops the mirror between the ends of a moving
# transform, rackfocus keeps it, docs/pbrt-v4.md); 256 spp each.
#
#   bash docs/accuracy/motion.sh [BINARY]   (default: a fresh target/release/rackfocus)
#   PBRT=/path/to/pbrt bash docs/accuracy/motion.sh   (first renders the references anew)
#
# The references in docs/accuracy/motion/ (NAME-pbrt-v4-WxH-1024spp.exr) are pbrt-v4's
# (5f7a606, built from its public repository outside the project, --nthreads 2) renders of
# the files as rendered here: killeroo-moving's as shipped with only the resolution and
# pixelsamples changed. Writes docs/accuracy/motion/: NAME-{rackfocus,pbrt-v4,diff}.png (red:
# rackfocus brighter, blue: darker, full at 25%), NAME-{diff,render}.json,
# killeroo-moving-still.png (its shutter shut at the start, to show the blur) and README.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ge 1 ]; then R="$1"; else cargo build -q --release; R=target/release/rackfocus; fi
data=../shared/data/scenes/killeroos
[ -f "$data/killeroo-moving.pbrt" ] || { echo "motion.sh: $data is absent" >&2; exit 2; }
out=docs/accuracy/motion
mkdir -p "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
. docs/accuracy/compare.sh
# killeroo-moving at the reference's size, beside the shipped geometry.
ln -s "$(cd "$data" && pwd)/geometry" "$tmp/geometry"
sed -e 's/"integer \([xy]\)resolution" \[ [0-9]* \]/"integer \1resolution" [ 256 ]/' \
    -e 's/"integer pixelsamples" \[ [0-9]* \]/"integer pixelsamples" [ 1024 ]/' \
    "$data/killeroo-moving.pbrt" > "$tmp/km.pbrt"
grep -q '\[ 256 \]' "$tmp/km.pbrt" && grep -q '\[ 1024 \]' "$tmp/km.pbrt"
compare() { # NAME SCENE REFERENCE [WARNED]: WARNED, the warning the scene must give
  local name=$1 scene=$2 ref=$3 warned=${4:-none}
  if [ -n "${PBRT:-}" ]; then
    "$PBRT" --quiet --nthreads 2 --outfile "$tmp/ref.exr" "$scene"
    mv "$tmp/ref.exr" "$ref"
  fi
  [ -f "$ref" ] || { echo "motion.sh: $ref is absent (give PBRT to render it)" >&2; exit 2; }
  compare_one "$out" "$name" "$scene" "$ref" "$name-rackfocus.png" "$name-pbrt-v4.png" \
    "$warned" --spp 256
}
compare killeroo-moving "$tmp/km.pbrt" "$out/killeroo-moving-pbrt-v4-256x256-1024spp.exr"
compare moving-camera scenes/moving-camera.pbrt "$out/moving-camera-pbrt-v4-96x72-1024spp.exr"
{ echo "Scale -1 1 1"; cat scenes/moving-camera.pbrt; } > "$tmp/mirrored.pbrt"
compare moving-camera-mirrored "$tmp/mirrored.pbrt" \
  "$out/moving-camera-mirrored-pbrt-v4-96x72-1024spp.exr" "mirroring transform"
# The still: killeroo-moving converted, its shutter shut at the start.
"$R" convert "$tmp/km.pbrt" -o "$tmp/km.toml" 2> "$tmp/err" || { cat "$tmp/err" >&2; exit 1; }
python3 - "$tmp/km.toml" <<'PY'
import re, sys
p = sys.argv[1]
s = open(p).read()
s, n = re.subn(r"(?m)^\[camera\]\n", "[camera]\nshutter = [0.0, 0.0]\n", s)
assert n == 1, "no [camera] section"
open(p, "w").write(s)
PY
"$R" render "$tmp/km.toml" --spp 64 -o "$tmp/still.exr" --png "$out/killeroo-moving-still.png" \
  > /dev/null 2> "$tmp/err" || { cat "$tmp/err" >&2; exit 1; }
python3 - "$out" "$("$R" --version)" > "$out/README.md" <<'PY'
import sys
sys.path.insert(0, "docs/accuracy")
from means import cells
out, version = sys.argv[1], sys.argv[2]
print("# Motion blur against pbrt-v4\n")
print(f"{version}, 256 spp, both cores, against pbrt-v4 5f7a606 (spectral, 1024 spp) at the "
      "same size: pbrt-v4-scenes' `killeroo-moving.pbrt` (Apache-2.0; see "
      "`../shared/data/MANIFEST.md`), two killeroos under `ActiveTransform`, and "
      "`scenes/moving-camera.pbrt`, a camera sliding and turning over part of the interval "
      "past a ball that rises and turns, and that scene mirrored (`Scale -1 1 1` first): "
      "pbrt-v4 drops the mirror of a moving transform between its ends, rackfocus keeps it "
      "(docs/pbrt-v4.md), so there the images part. Written by `docs/accuracy/motion.sh`.\n")
print("| scene | R | G | B | all | 12x12 blocks within 5% | CPU s |")
print("|---|---|---|---|---|---|---|")
rows = (("killeroo-moving", "256x256"), ("moving-camera", "96x72"),
        ("moving-camera-mirrored", "96x72"))
for name, size in rows:
    print(f"| {name} {size} | {cells(out, name, 1)[0]} |")
print("\nMeans are rackfocus / pbrt-v4 per channel. rackfocus, pbrt-v4, where rackfocus is "
      "brighter (red) or darker (blue), full at 25%, and for killeroo-moving rackfocus with "
      "the shutter shut at the start (a still, 64 spp):\n")
for name, _ in rows:
    print(f"![rackfocus]({name}-rackfocus.png) ![pbrt-v4]({name}-pbrt-v4.png) "
          f"![difference]({name}-diff.png)" +
          (" ![still](killeroo-moving-still.png)" if name == "killeroo-moving" else "") + "\n")
PY
cat "$out/README.md"
