#!/usr/bin/env bash
# Time and size of each lossless EXR compression (crates/core/examples/exr_compression.rs)
# on three renders: the benchmark frame, a full-HD frame, and a mesh scene. Writes
# docs/perf/exr-compression.txt. One run; the writes are interleaved, medians of 9.
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build -q --release -p rackfocus-core --example exr_compression
X=target/release/examples/exr_compression
{
  $X scenes/spheres-dof.toml 320x240 64
  echo
  $X scenes/spheres-dof.toml 1920x1080 16
  echo
  $X scenes/bunny-dof.toml 640x480 16
} | tee docs/perf/exr-compression.txt
