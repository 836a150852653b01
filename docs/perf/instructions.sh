#!/usr/bin/env bash
# Instructions per sample of the benchmark scenes (and, with ../shared/data, of coffee and
# killeroo-coated-gold, whose coated materials are pbrt-v4's layered walk), counted by callgrind: repeatable on a
# shared, noisy machine (the same binary and inputs give the same count), so a small change
# to the sample path can be judged by it where seconds cannot. Each scene is rendered on one
# thread at two sample counts; the difference over the extra samples is the per-sample cost,
# free of the fixed costs (loading, BVH build, writing the EXR).
#
#   bash docs/perf/instructions.sh [BINARY]     (default: a fresh target/release/rackfocus)
#
# Writes docs/perf/instructions.txt. Compare two builds by running it with each binary.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ge 1 ]; then R="$1"; else cargo build -q --release; R=target/release/rackfocus; fi
command -v valgrind >/dev/null || { echo "instructions.sh: valgrind is not installed" >&2; exit 2; }
out=docs/perf/instructions.txt
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
count() { # scene-file width height spp -> instructions
  valgrind --tool=callgrind --callgrind-out-file=/dev/null "$R" render "$1" \
    --threads 1 --width "$2" --height "$3" --spp "$4" -o "$tmp/x.exr" 2>&1 \
    | sed -n 's/.*Collected : \([0-9]*\).*/\1/p'
}
{
  echo "# Instructions per sample (callgrind), one thread, $("$R" --version)"
  echo "# scene, size, spp a -> b: instructions at a, at b, per extra sample"
  data=../shared/data/scenes
  scenes=("spheres-dof scenes/spheres-dof.toml 160 120 2 6"
    "cornell-dof scenes/cornell-dof.toml 100 100 2 6" "bunny-dof scenes/bunny-dof.toml 100 75 2 6")
  if [ -d "$data" ]; then
    scenes+=("coffee $data/coffee/scene-v4.pbrt 40 50 2 6"
      "killeroo-coated-gold $data/killeroos/killeroo-coated-gold.pbrt 50 50 2 6")
  else
    echo "# coffee and killeroo-coated-gold left out: $data is absent"
  fi
  for s in "${scenes[@]}"; do
    set -- $s
    a=$(count "$2" "$3" "$4" "$5")
    b=$(count "$2" "$3" "$4" "$6")
    per=$(( (b - a) / ($3 * $4 * ($6 - $5)) ))
    echo "$1 ${3}x${4} spp $5 -> $6: $a, $b, $per per sample"
  done
} | tee "$out"
