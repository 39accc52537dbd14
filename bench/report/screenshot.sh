#!/usr/bin/env bash
# Runs the pipeline on a dev scene and screenshots its report.html in headless Chromium
# (apt-get install chromium), so the page can be looked at:
#   bench/report/screenshot.sh [SCENE] [OUT]      (default: lund_door, bench/out/report-<scene>)
# Writes OUT/report.html and OUT/report.png (1300 px wide, the whole page).
set -euo pipefail
cd "$(dirname "$0")/../.."
scene="${1:-lund_door}"
out="${2:-bench/out/report-$scene}"
data="../shared/data/$scene"
cargo build --profile bench-fast -q -p gluemap-cli
target/bench-fast/gluemap -q --config /dev/null \
  --set "run.images=\"$(realpath "$data/images")\"" --set "run.ground_truth=\"$(realpath "$data/gt")\"" \
  --set "run.output=\"$(realpath -m "$out")\""
chromium --headless --no-sandbox --disable-gpu --hide-scrollbars --window-size=1300,5200 \
  --screenshot="$(realpath -m "$out")/report.png" "file://$(realpath "$out")/report.html" 2>/dev/null
echo "$out/report.png"
