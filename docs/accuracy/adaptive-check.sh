#!/usr/bin/env bash
# A first side-by-side look at adaptive sampling against uniform 256 spp on spheres-dof:
# CPU seconds, mean spp and RMSE against a 4096-spp reference of another seed. Writes
# docs/accuracy/adaptive-check.txt. (`bench error --noise-threshold`, with the SVG and the
# three scenes issue 12 asks for, is still to come.)
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build -q --release
R=target/release/rackfocus
S=scenes/spheres-dof.toml
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
out=docs/accuracy/adaptive-check.txt
$R render $S --spp 4096 --seed 99 -o "$T/ref.exr" >/dev/null 2>&1
{
  echo "# spheres-dof 320x240, RMSE against 4096 spp (seed 99); one run each, both cores"
  echo "# budget cpu_seconds mean_spp rmse mean"
  row() {
    local name=$1; shift
    local j; j=$($R render $S -o "$T/$name.exr" --json "$@" 2>/dev/null)
    local d; d=$($R diff "$T/ref.exr" "$T/$name.exr" --json || true)
    python3 -c "import json,sys; a=json.loads(sys.argv[1]); b=json.loads(sys.argv[2]); print(sys.argv[3], round(a['cpu_seconds'],2), round(a['mean_spp'],1), '%.6f' % b['rmse'], '%.6f' % b['mean_b'])" "$j" "$d" "$name"
  }
  row uniform-256 --spp 256
  for t in 0.04 0.03 0.02 0.015; do row "adaptive-$t" --spp 2048 --noise-threshold $t; done
} > "$out"
cat "$out"
