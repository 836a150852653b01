#!/usr/bin/env bash
# rackfocus's participating media against pbrt-v4's volpath on scenes/fog-box.pbrt (a box
# in coloured fog, a glass ball of smoke, a ball of smoke bounded by an interface), at the
# reference's size and spp, in RGB and in the spectral mode.
#
#   bash docs/accuracy/media.sh [BINARY]   (default: a fresh target/release/rackfocus)
#   PBRT=/path/to/pbrt bash docs/accuracy/media.sh   (first renders the reference anew)
#
# The reference, docs/accuracy/media/fog-box-pbrt-v4-96x96-2048spp.exr, is pbrt-v4's
# (5f7a606, built from its public repository outside the project) render of the file as
# it is here. Writes docs/accuracy/media/: fog-box[-spectral]-rackfocus.png,
# fog-box-pbrt-v4.png, fog-box[-spectral]-diff.png (red: rackfocus brighter, blue:
# darker, full at 25%), fog-box[-spectral]-{diff,render}.json and README.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ge 1 ]; then R="$1"; else cargo build -q --release; R=target/release/rackfocus; fi
out=docs/accuracy/media
ref=$out/fog-box-pbrt-v4-96x96-2048spp.exr
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
. docs/accuracy/compare.sh
if [ -n "${PBRT:-}" ]; then
  "$PBRT" --quiet --nthreads 1 --outfile "$tmp/ref.exr" scenes/fog-box.pbrt
  mv "$tmp/ref.exr" "$ref"
fi
[ -f "$ref" ] || { echo "media.sh: $ref is absent (give PBRT to render it)" >&2; exit 2; }
for mode in rgb spectral; do
  if [ "$mode" = rgb ]; then tag=""; flag=(); else tag="-spectral"; flag=(--spectral); fi
  compare_one "$out" "fog-box$tag" scenes/fog-box.pbrt "$ref" "fog-box$tag-rackfocus.png" \
    fog-box-pbrt-v4.png any --threads 1 "${flag[@]}"
done
python3 - "$out" "$("$R" --version)" > "$out/README.md" <<'PY'
import sys
sys.path.insert(0, "docs/accuracy")
from means import cells
out, version = sys.argv[1], sys.argv[2]
print("# Participating media against pbrt-v4\n")
print(f"{version} on `scenes/fog-box.pbrt` at the reference's size and spp, one thread; "
      "pbrt-v4 5f7a606 (`volpath`, spectral) rendered the reference. Written by "
      "`docs/accuracy/media.sh`.\n")
print("| mode | R | G | B | all | 12x12 blocks within 5% | CPU s |")
print("|---|---|---|---|---|---|---|")
for mode, tag in (("RGB", ""), ("spectral", "-spectral")):
    print(f"| {mode} | {cells(out, f'fog-box{tag}', 0)[0]} |")
print("\nMeans are rackfocus / pbrt-v4 per channel. rackfocus in RGB, in the spectral "
      "mode, pbrt-v4, then where rackfocus is brighter (red) or darker (blue), full at "
      "25%, in RGB and spectral:\n")
print("![rackfocus](fog-box-rackfocus.png) ![rackfocus, spectral](fog-box-spectral-rackfocus.png) "
      "![pbrt-v4](fog-box-pbrt-v4.png) ![difference](fog-box-diff.png) "
      "![difference, spectral](fog-box-spectral-diff.png)")
PY
cat "$out/README.md"
