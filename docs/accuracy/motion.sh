#!/usr/bin/env bash
# rackfocus's motion blur against pbrt-v4's on pbrt-v4-scenes' killeroo-moving
# (../shared/data/scenes/killeroos/killeroo-moving.pbrt: two killeroos moving under
# ActiveTransform), at the reference's size and 256 spp.
#
#   bash docs/accuracy/motion.sh [BINARY]   (default: a fresh target/release/rackfocus)
#   PBRT=/path/to/pbrt bash docs/accuracy/motion.sh   (first renders the reference anew)
#
# The reference, docs/accuracy/motion/killeroo-moving-pbrt-v4-256x256-1024spp.exr, is
# pbrt-v4's (5f7a606, built from its public repository outside the project) render of the
# shipped file with only the resolution and pixelsamples changed, as here. Writes
# docs/accuracy/motion/: killeroo-moving-{rackfocus,still,pbrt-v4,diff}.png (red:
# rackfocus brighter, blue: darker, full at 25%; the still is the scene with its shutter
# shut at the start, to show the blur), killeroo-moving-{diff,render}.json and README.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ge 1 ]; then R="$1"; else cargo build -q --release; R=target/release/rackfocus; fi
data=../shared/data/scenes/killeroos
[ -f "$data/killeroo-moving.pbrt" ] || { echo "motion.sh: $data is absent" >&2; exit 2; }
out=docs/accuracy/motion
mkdir -p "$out"
ref=$out/killeroo-moving-pbrt-v4-256x256-1024spp.exr
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# The shipped file at the reference's size, beside the shipped geometry.
ln -s "$(cd "$data" && pwd)/geometry" "$tmp/geometry"
sed -e 's/"integer \([xy]\)resolution" \[ [0-9]* \]/"integer \1resolution" [ 256 ]/' \
    -e 's/"integer pixelsamples" \[ [0-9]* \]/"integer pixelsamples" [ 1024 ]/' \
    "$data/killeroo-moving.pbrt" > "$tmp/km.pbrt"
grep -q '\[ 256 \]' "$tmp/km.pbrt" && grep -q '\[ 1024 \]' "$tmp/km.pbrt"
if [ -n "${PBRT:-}" ]; then
  "$PBRT" --quiet --nthreads 2 --outfile "$tmp/ref.exr" "$tmp/km.pbrt"
  mv "$tmp/ref.exr" "$ref"
fi
[ -f "$ref" ] || { echo "motion.sh: $ref is absent (give PBRT to render it)" >&2; exit 2; }
"$R" render "$tmp/km.pbrt" --spp 256 -o "$tmp/km.exr" --json \
  > "$out/killeroo-moving-render.json" 2> "$tmp/err" || { cat "$tmp/err" >&2; exit 1; }
if grep -qi warning "$tmp/err"; then cat "$tmp/err" >&2; exit 1; fi
rc=0
"$R" diff --json "$tmp/km.exr" "$ref" --png-a "$out/killeroo-moving-rackfocus.png" \
  --png-b "$out/killeroo-moving-pbrt-v4.png" --diff-png "$out/killeroo-moving-diff.png" \
  > "$out/killeroo-moving-diff.json" || rc=$?
[ "$rc" -le 1 ] || exit "$rc"
# The still: the scene converted, its shutter shut at the start.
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
import json, sys
out, version = sys.argv[1], sys.argv[2]
d = json.load(open(f"{out}/killeroo-moving-diff.json"))
r = json.load(open(f"{out}/killeroo-moving-render.json"))
print("# Motion blur against pbrt-v4\n")
print(f"{version} on pbrt-v4-scenes' `killeroo-moving.pbrt` (Apache-2.0; see "
      "`../shared/data/MANIFEST.md`) at the reference's size, 256 spp, both cores; pbrt-v4 "
      "5f7a606 (spectral, 1024 spp) rendered the reference. Written by "
      "`docs/accuracy/motion.sh`.\n")
print("| R | G | B | all | 12x12 blocks within 5% | CPU s |")
print("|---|---|---|---|---|---|")
cells = " | ".join(f"{a / b:.3f}" for a, b in zip(d["means_a"], d["means_b"]))
print(f"| {cells} | {d['mean_a'] / d['mean_b']:.3f} | "
      f"{100 * d['blocks_within_5pct']:.0f}% | {r['cpu_seconds']:.0f} |")
print("\nMeans are rackfocus / pbrt-v4 per channel. rackfocus, pbrt-v4, where rackfocus is "
      "brighter (red) or darker (blue), full at 25%, and rackfocus with the shutter shut at "
      "the start (a still, 64 spp):\n")
print("![rackfocus](killeroo-moving-rackfocus.png) ![pbrt-v4](killeroo-moving-pbrt-v4.png) "
      "![difference](killeroo-moving-diff.png) ![still](killeroo-moving-still.png)")
PY
cat "$out/README.md"
