#!/usr/bin/env bash
# Regenerates the cluster figures the README and docs/cluster/farm.md quote:
#   docs/cluster/capacity.txt  the coordinator's capacity (results merged per second, with and
#                              without checkpoints) and the 1,000-job load test
#   docs/cluster/overhead.md   `cluster` against `render`, the cost of result checks, and
#                              the worker-count table
#   docs/cluster/animate.txt   a focus pull on a local farm against the same frames rendered here
#   docs/cluster/model.txt     the crash-anywhere model over 100,000 seeds
#   docs/cluster/soak.md       half an hour of a farm with every fault at once (needs root
#                              for the full-disk episode; skip it with SKIP_SOAK=1), and
#                              soak-fraction-0.02.md, five minutes of it at the default
#                              verify fraction
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release
cargo bench -p rackfocus-coordinator --bench capacity 2>/dev/null | tee docs/cluster/capacity.txt
./target/release/rackfocus bench cluster -o docs/cluster/overhead.md
./target/release/rackfocus bench animate | tee docs/cluster/animate.txt
cargo bench -p rackfocus-coordinator --bench model -- 100000 2>/dev/null | tee docs/cluster/model.txt
if [ "${SKIP_SOAK:-0}" != 1 ]; then
  ./target/release/rackfocus bench soak -o docs/cluster/soak.md
  # The same faults at the default fraction, for five minutes: it fails by design (lies on
  # units never traced again are merged), and the report says how many frames differ.
  ./target/release/rackfocus bench soak --minutes 5 --jobs 6 --verify-fraction 0.02 \
    -o docs/cluster/soak-fraction-0.02.md || true
fi
