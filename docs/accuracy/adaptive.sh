#!/usr/bin/env bash
# Adaptive against uniform sampling, RMSE against CPU time, on the three benchmark scenes:
# writes docs/accuracy/adaptive/{spheres,cornell,bunny}/ (results.csv, error-vs-time.svg,
# README.md with the CPU-time fraction adaptive needs to reach uniform 256 spp's RMSE) and a
# sample map of one adaptive render of each, and spheres/bound.txt (the least CPU time
# an oracle allocation needs). One run each, both cores.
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
bench spheres spheres-dof 4096 0.06,0.04,0.03,0.02 1024
bench cornell cornell-dof 4096 0.3,0.2,0.1,0.05 1024
bench bunny bunny-dof 2048 0.4,0.2,0.1,0.05 1024
# Where the samples went: one adaptive render of each scene as a heat map.
$R render scenes/spheres-dof.toml --spp 1024 --noise-threshold 0.03 -o "$out/spheres/a.exr" --png-spp "$out/spheres/samples.png" --png "$out/spheres/image.png"
$R render scenes/cornell-dof.toml --spp 1024 --noise-threshold 0.1 -o "$out/cornell/a.exr" --png-spp "$out/cornell/samples.png" --png "$out/cornell/image.png"
$R render scenes/bunny-dof.toml --spp 1024 --noise-threshold 0.05 -o "$out/bunny/a.exr" --png-spp "$out/bunny/samples.png" --png "$out/bunny/image.png"
rm -f "$out"/*/a.exr
# The least CPU time any choice of per-pixel sample counts could take to reach uniform 256
# spp's RMSE (oracles that know each pixel's variance or another render's errors).
cargo run -q --release -p rackfocus-core --example allocation_bound -- scenes/spheres-dof.toml > "$out/spheres/bound.txt"
