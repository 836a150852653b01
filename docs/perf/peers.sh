#!/usr/bin/env bash
# rackfocus beside Mitsuba 3 and pbrt-v4, measured side by side in one run, written to
# docs/perf/peers.md (docs/perf/peers.py does the work and says how each figure is made).
#
#   PBRT=/path/to/pbrt MITSUBA=/path/to/python bash docs/perf/peers.sh [BINARY]
#
# PBRT: a pbrt-v4 binary. MITSUBA: a Python with `mitsuba` (3.9.1 was measured: pip install
# mitsuba==3.9.1; its llvm_ad_rgb variant needs libLLVM, Debian's libllvm19) and numpy.
# Nothing of either is built or kept in the project. With neither, the last peers.md is left
# as it is; with one, the other's rows are left out and the file says so. BINARY defaults to
# a fresh target/release/rackfocus. About 15 minutes on 2 cores with both peers.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ge 1 ]; then R="$1"; else cargo build -q --release; R=target/release/rackfocus; fi
pbrt="${PBRT:+$(realpath "$PBRT")}"
mitsuba="${MITSUBA:-}"
if [ -n "$pbrt" ] && ! [ -x "$pbrt" ]; then
  echo "peers.sh: PBRT=$pbrt is not an executable" >&2; exit 2
fi
if [ -n "$mitsuba" ] && ! "$mitsuba" -c 'import mitsuba, numpy; mitsuba.set_variant("llvm_ad_rgb")' 2> /dev/null; then
  echo "peers.sh: MITSUBA=$mitsuba cannot import mitsuba and numpy or set llvm_ad_rgb" >&2; exit 2
fi
if [ -z "$pbrt" ] && [ -z "$mitsuba" ]; then
  echo "peers.sh: neither PBRT nor MITSUBA is given: docs/perf/peers.md is left as it is" >&2
  exit 0
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3 docs/perf/peers.py "$R" "$pbrt" "$mitsuba" "$work/peers.md" "$work"
mv "$work/peers.md" docs/perf/peers.md
cat docs/perf/peers.md
