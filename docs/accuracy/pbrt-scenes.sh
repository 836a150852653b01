#!/usr/bin/env bash
# Real pbrt-v4 scenes from ../shared/data, rendered as shipped at SPP samples per pixel
# (256 unless set) and compared with their Tungsten references: image means and RMSE by
# `rackfocus diff`, and our render as a PNG beside the reference's, for docs/README.
#
#   bash docs/accuracy/pbrt-scenes.sh [BINARY]   (default: a fresh target/release/rackfocus)
#
# Writes docs/accuracy/pbrt-scenes/: SCENE-render.json (render --json), SCENE-diff.json
# (diff --json, a = rackfocus, b = Tungsten), SCENE-rackfocus.png, SCENE-tungsten.png
# (the reference's own PNG, copied) and summary.txt; a scene that does not load gets its
# error in summary.txt instead.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ge 1 ]; then R="$1"; else cargo build -q --release; R=target/release/rackfocus; fi
SPP=${SPP:-256}
data=../shared/data/scenes
[ -d "$data" ] || { echo "pbrt-scenes.sh: $data is absent" >&2; exit 2; }
out=docs/accuracy/pbrt-scenes
mkdir -p "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
summary="$out/summary.txt"
echo "# pbrt-v4 scenes as shipped, $SPP spp, against Tungsten; $("$R" --version)" > "$summary"
for scene in coffee classroom; do
  if ! "$R" render "$data/$scene/scene-v4.pbrt" --spp "$SPP" -o "$tmp/$scene.exr" \
      --png "$tmp/$scene.png" --json > "$tmp/$scene-render.json" 2> "$tmp/$scene.err"; then
    echo "$scene: does not render: $(grep -m1 'error' "$tmp/$scene.err" | sed "s|$data/||")" >> "$summary"
    continue
  fi
  cp "$tmp/$scene-render.json" "$out/$scene-render.json"
  cp "$tmp/$scene.png" "$out/$scene-rackfocus.png"
  cp "$data/$scene/TungstenRender.png" "$out/$scene-tungsten.png"
  # diff exits 1 when the images differ, as cmp does; 2 is an error.
  rc=0
  "$R" diff --json "$tmp/$scene.exr" "$data/$scene/TungstenRender.exr" > "$out/$scene-diff.json" || rc=$?
  [ "$rc" -le 1 ] || exit "$rc"
  python3 - "$scene" "$out/$scene-diff.json" "$out/$scene-render.json" >> "$summary" <<'PY'
import json, sys
scene, d, r = sys.argv[1], json.load(open(sys.argv[2])), json.load(open(sys.argv[3]))
ratio = d["mean_a"] / d["mean_b"]
print(f"{scene}: mean {d['mean_a']:.4f} vs Tungsten {d['mean_b']:.4f} "
      f"({100 * (ratio - 1):+.1f}%), RMSE {d['rmse']:.4f}, "
      f"{r['width']}x{r['height']}, {r['cpu_seconds']:.0f} CPU-s")
PY
done
cat "$summary"
