#!/usr/bin/env bash
# The live view's screenshot in docs: the browser test (tests/cli/web.rs) renders a frame
# on a two-worker farm, pauses the workers at 40% of the units and photographs the page,
# here into docs/web/live-view.png. Needs what the test needs (Debian's chromium, node,
# tests/web's playwright-core: `npm ci --prefix tests/web`).
set -euo pipefail
cd "$(dirname "$0")/../.."
RACKFOCUS_VIEW_SCREENSHOT="$PWD/docs/web/live-view.png" \
  cargo test --test cli -- --exact --nocapture \
  web::the_page_shows_the_frame_filling_in_with_tiles_coloured_by_worker
test -s docs/web/live-view.png
echo "wrote docs/web/live-view.png"
