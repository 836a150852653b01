#!/usr/bin/env bash
# The spectral mode's cost against RGB, side by side: samples per CPU-second of
# `render --threads 1 --json` (cpu_seconds: the render, not the load), RGB and --spectral
# run in turn, RUNS pairs (default 5); medians, ranges and the median of the pairs' ratios.
# spheres-dof at 320x240 and 16 spp; coffee (pbrt-v4's, ../shared/data) at 200x250, 16 spp.
#
#   bash docs/perf/spectral.sh [BINARY]   (default: a fresh target/release/rackfocus)
#
# Writes docs/perf/spectral.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ge 1 ]; then R="$1"; else cargo build -q --release; R=target/release/rackfocus; fi
runs=${RUNS:-5}
out=docs/perf/spectral.md
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
coffee=../shared/data/scenes/coffee/scene-v4.pbrt
scenes=("spheres-dof scenes/spheres-dof.toml 320 240")
if [ -f "$coffee" ]; then scenes+=("coffee $coffee 200 250"); else
  echo "spectral.sh: $coffee is absent; spheres-dof only" >&2; fi
rate() { # scene width height [--spectral] -> samples per CPU-second
  "$R" render "$1" --threads 1 --width "$2" --height "$3" --spp 16 ${4:+"$4"} --json \
    -o "$tmp/x.exr" 2> "$tmp/err" | jq -r '.width * .height * .spp / .cpu_seconds' \
    || { cat "$tmp/err" >&2; exit 1; }
}
for s in "${scenes[@]}"; do
  read -r name file w h <<< "$s"
  for k in $(seq "$runs"); do
    echo "$name $(rate "$file" "$w" "$h") $(rate "$file" "$w" "$h" --spectral)"
  done
done > "$tmp/rates"
python3 - "$tmp/rates" "$("$R" --version)" "$runs" > "$out" <<'PY'
import statistics as st, sys
rows, version, runs = sys.argv[1], sys.argv[2], sys.argv[3]
by = {}
for line in open(rows):
    name, rgb, spectral = line.split()
    by.setdefault(name, []).append((float(rgb), float(spectral)))
print("# The spectral mode against RGB\n")
print(f"{version}; `render --threads 1 --json`, 16 spp, RGB and `--spectral` in turn, "
      f"{runs} pairs. Written by `docs/perf/spectral.sh`.\n")
print("| scene | RGB, M samples per CPU-second | spectral | spectral / RGB (median of pairs) |")
print("|---|---|---|---|")
for name, pairs in by.items():
    rgb = [p[0] / 1e6 for p in pairs]
    spec = [p[1] / 1e6 for p in pairs]
    ratio = st.median(b / a for a, b in pairs)
    cell = lambda v: f"{st.median(v):.3f} ({min(v):.3f}-{max(v):.3f})"
    print(f"| {name} | {cell(rgb)} | {cell(spec)} | {ratio:.3f} |")
PY
cat "$out"
