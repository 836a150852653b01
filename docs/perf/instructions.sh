#!/usr/bin/env bash
# Instructions per sample of the benchmark scenes, counted by callgrind: repeatable on a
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
count() { # scene width height spp -> instructions
  valgrind --tool=callgrind --callgrind-out-file=/dev/null "$R" render "scenes/$1.toml" \
    --threads 1 --width "$2" --height "$3" --spp "$4" -o "$tmp/x.exr" 2>&1 \
    | sed -n 's/.*Collected : \([0-9]*\).*/\1/p'
}
{
  echo "# Instructions per sample (callgrind), one thread, $("$R" --version)"
  echo "# scene, size, spp a -> b: instructions at a, at b, per extra sample"
  for s in "spheres-dof 160 120 2 6" "cornell-dof 100 100 2 6" "bunny-dof 100 75 2 6"; do
    set -- $s
    a=$(count "$1" "$2" "$3" "$4")
    b=$(count "$1" "$2" "$3" "$5")
    per=$(( (b - a) / ($2 * $3 * ($5 - $4)) ))
    echo "$1 ${2}x${3} spp $4 -> $5: $a, $b, $per per sample"
  done
} | tee "$out"
