#!/usr/bin/env bash
# Runs every fuzz target for SECONDS each (default 600), two at a time, and writes
# fuzz/last-run.txt: per target, how long it ran, the inputs tried, the coverage reached and
# whether it found anything (a crash, hang or memory blow-up lands in fuzz/artifacts/TARGET:
# fix it and keep the input in fuzz/regressions/TARGET, which `cargo test` replays).
#   bash fuzz/run-all.sh [SECONDS]      needs a nightly toolchain and `cargo install cargo-fuzz`
#   bash fuzz/run-all.sh --summary      only rewrites last-run.txt from fuzz/logs
set -euo pipefail
cd "$(dirname "$0")"
targets=(pbrt mesh scene_toml image bundle result)
mkdir -p logs
if [ "${1:-}" != "--summary" ]; then
  secs=${1:-600}
  cargo +nightly fuzz build -O
  run() {
    cargo +nightly fuzz run -O "$1" -- -max_total_time="$secs" -rss_limit_mb=2048 -timeout=10 \
      -print_final_stats=1 > "logs/$1.txt" 2>&1 || echo "exit $?" >> "logs/$1.txt"
  }
  for ((i = 0; i < ${#targets[@]}; i += 2)); do
    run "${targets[i]}" &
    if [ -n "${targets[i + 1]:-}" ]; then run "${targets[i + 1]}" & fi
    wait
  done
fi
{
  echo "# cargo fuzz, one run per target (libFuzzer's final stats); $(date -u +%F)"
  printf '%-11s %9s %12s %8s %8s  %s\n' target seconds inputs cov corpus found
  for t in "${targets[@]}"; do
    f="logs/$t.txt"
    [ -f "$f" ] || { printf '%-11s not run\n' "$t"; continue; }
    runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$f" | grep -o '[0-9]*$' || echo "?")
    secs=$(grep -o 'Done [0-9]* runs in [0-9]* second' "$f" | grep -o 'in [0-9]*' | grep -o '[0-9]*' || echo "?")
    cov=$(grep -o 'cov: [0-9]*' "$f" | tail -n 1 | grep -o '[0-9]*' || echo "?")
    corp=$(grep -o 'corp: [0-9]*' "$f" | tail -n 1 | grep -o '[0-9]*' || echo "?")
    if grep -qE '^==[0-9]+== ?ERROR|panicked at|SUMMARY: libFuzzer' "$f"; then found="FOUND: see logs/$t.txt"; else found="nothing"; fi
    printf '%-11s %9s %12s %8s %8s  %s\n' "$t" "$secs" "$runs" "$cov" "$corp" "$found"
  done
} > last-run.txt
cat last-run.txt
