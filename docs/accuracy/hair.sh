#!/usr/bin/env bash
# rackfocus's hair (pbrt-v4's HairBxDF on curves) against pbrt-v4's on scenes/hair.pbrt (two
# wisps of fibers, one given by its reflectance, one by its eumelanin), at the reference's
# size, 256 spp here, in RGB and in the spectral mode; and the same fibers read as diffuse
# 0.5 (what the importer did before it read hair), to show what the comparison tells apart.
#
#   bash docs/accuracy/hair.sh [BINARY]   (default: a fresh target/release/rackfocus)
#   PBRT=/path/to/pbrt bash docs/accuracy/hair.sh   (first renders the reference anew)
#
# The reference, docs/accuracy/hair/hair-pbrt-v4-96x96-1024spp.exr, is pbrt-v4's (5f7a606,
# built from its public repository outside the project) render of the file as it is here.
# Writes docs/accuracy/hair/: hair[-spectral|-diffuse]-rackfocus.png, hair-pbrt-v4.png,
# hair[-spectral|-diffuse]-diff.png (red: rackfocus brighter, blue: darker, full at 25%),
# hair[-spectral|-diffuse]-{diff,render}.json and README.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ge 1 ]; then R="$1"; else cargo build -q --release; R=target/release/rackfocus; fi
out=docs/accuracy/hair
ref=$out/hair-pbrt-v4-96x96-1024spp.exr
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
. docs/accuracy/compare.sh
if [ -n "${PBRT:-}" ]; then
  "$PBRT" --quiet --nthreads 2 --outfile "$tmp/ref.exr" scenes/hair.pbrt
  mv "$tmp/ref.exr" "$ref"
fi
[ -f "$ref" ] || { echo "hair.sh: $ref is absent (give PBRT to render it)" >&2; exit 2; }
sed 's/Material "hair"/Material "diffuse" "rgb reflectance" [0.5 0.5 0.5] #/' scenes/hair.pbrt \
  > "$tmp/diffuse.pbrt"
for mode in rgb spectral diffuse; do
  scene=scenes/hair.pbrt; flag=()
  case $mode in
    rgb) tag="" ;;
    spectral) tag="-spectral"; flag=(--spectral) ;;
    diffuse) tag="-diffuse"; scene="$tmp/diffuse.pbrt" ;;
  esac
  compare_one "$out" "hair$tag" "$scene" "$ref" "hair$tag-rackfocus.png" hair-pbrt-v4.png none \
    --spp 256 "${flag[@]}"
done
python3 - "$out" "$("$R" --version)" > "$out/README.md" <<'PY'
import sys
sys.path.insert(0, "docs/accuracy")
from means import cells
out, version = sys.argv[1], sys.argv[2]
print("# Hair against pbrt-v4\n")
print(f"{version} on `scenes/hair.pbrt` at the reference's size, 256 spp, both cores; "
      "pbrt-v4 5f7a606 (`path`, spectral, 1024 spp) rendered the reference. The last row "
      "reads the fibers as diffuse 0.5 instead, as the importer did before it read `hair`. "
      "Written by `docs/accuracy/hair.sh`.\n")
print("| mode | R | G | B | all | 12x12 blocks within 5% | CPU s |")
print("|---|---|---|---|---|---|---|")
for mode, tag in (("RGB", ""), ("spectral", "-spectral"), ("diffuse 0.5", "-diffuse")):
    print(f"| {mode} | {cells(out, f'hair{tag}', 1)[0]} |")
print("\nMeans are rackfocus / pbrt-v4 per channel. rackfocus in RGB, in the spectral mode, "
      "with diffuse fibers, pbrt-v4, then where rackfocus is brighter (red) or darker (blue), "
      "full at 25%, in the same order:\n")
print("![rackfocus](hair-rackfocus.png) ![spectral](hair-spectral-rackfocus.png) "
      "![diffuse](hair-diffuse-rackfocus.png) ![pbrt-v4](hair-pbrt-v4.png) "
      "![difference](hair-diff.png) ![spectral](hair-spectral-diff.png) "
      "![diffuse](hair-diffuse-diff.png)")
PY
cat "$out/README.md"
