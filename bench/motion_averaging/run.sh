#!/usr/bin/env bash
# Motion-averaging benchmark: scale runs (1,000 and 10,000 images) and the pycolmap rotation-
# averaging anchor on identical relative rotations, all in one run on this machine.
# Usage: bench/motion_averaging/run.sh [PROFILE]   (PROFILE: release (default) or bench-fast)
set -euo pipefail
cd "$(dirname "$0")/../.."
profile="${1:-release}"
cargo build --profile "$profile" -p gluemap-core --example motion_averaging_bench
bin="target/$profile/examples/motion_averaging_bench"
py="${PYTHON:-.venv/bin/python}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

echo "## robustness: 200-image ring, 1° rotation / 2° direction noise, 10 % outlier stars"
"$bin" 200 --scene ring --eval --anchor-dir "$tmp/ring200"
echo "## anchor (same edges as pycolmap)"
"$py" tests/python/motion_averaging_anchor.py "$tmp/ring200" 2>/dev/null

echo "## scale: 1,000 images (grid), 25 neighbours"
"$bin" 1000 --anchor-dir "$tmp/grid1000" --eval
"$py" tests/python/motion_averaging_anchor.py "$tmp/grid1000" 2>/dev/null

echo "## scale: 10,000 images (grid), 25 neighbours"
"$bin" 10000 --anchor-dir "$tmp/grid10000"
"$py" tests/python/motion_averaging_anchor.py "$tmp/grid10000" 2>/dev/null
