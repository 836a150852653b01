#!/usr/bin/env bash
# Adaptive against uniform sampling, error against CPU time, on the three benchmark scenes:
# writes docs/accuracy/adaptive/{spheres,cornell,bunny}/ (results.csv, error-vs-time.svg and
# relmse-vs-time.svg, README.md with the CPU-time fraction adaptive needs to reach uniform
# 64 to 512 spp's relative MSE and the mean absolute error and image mean there), a sample
# map of one adaptive render of each, and bound.txt (the least CPU time an oracle allocation
# needs, by RMSE and by relative MSE). The same thresholds on every scene; references at 16x
# uniform 256's spp, with seeds of their own. One run each, both cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build -q --release
R=target/release/rackfocus
out=docs/accuracy/adaptive
mkdir -p "$out"
bench() { # name scene reference-spp thresholds max-spp
  $R bench error "scenes/$2.toml" --sampler sobol --spp 64,128,256,512 \
    --noise-threshold "$4" --adaptive-max-spp "$5" --reference-spp "$3" -o "$out/$1"
}
T=0.2,0.1,0.05,0.03,0.02,0.014,0.01,0.006
bench spheres spheres-dof 4096 $T 1024
bench cornell cornell-dof 4096 $T 1024
bench bunny bunny-dof 4096 $T 1024
# Where the samples went: one adaptive render of each scene as a heat map.
for s in spheres cornell bunny; do
  $R render "scenes/$s-dof.toml" --spp 1024 --noise-threshold 0.03 -o "$out/$s/a.exr" \
    --png-spp "$out/$s/samples.png" --png "$out/$s/image.png"
done
rm -f "$out"/*/a.exr
# The least CPU time any choice of per-pixel sample counts could take to reach uniform 256
# spp's RMSE and relative MSE (oracles that know each pixel's variance or another render's
# errors).
for s in spheres cornell bunny; do
  cargo run -q --release -p rackfocus-core --example allocation_bound -- "scenes/$s-dof.toml" > "$out/$s/bound.txt"
done
