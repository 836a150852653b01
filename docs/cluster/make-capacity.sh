#!/usr/bin/env bash
# Regenerates docs/cluster/capacity.txt: the coordinator's capacity (results merged per
# second) and the 1,000-job load test (memory, status size, slowest RPCs).
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo bench -p rackfocus-coordinator --bench capacity 2>/dev/null | tee docs/cluster/capacity.txt
