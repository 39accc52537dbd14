#!/usr/bin/env bash
# Overhead of the Python bridge per star: stars of 26 images at 518 px (a 26-image turntable,
# 518x388, every image a neighbour of every other), the standin-gt adapter through the bridge.
# Prints, per star, the bridge's total time, the time inside the adapter's reconstruct_star and
# the difference (dict building, the call, reading the members back, depth handed over without
# a copy), then the medians.
#   bench/bridge/overhead.sh [WORK]        (default bench/out/bridge)
set -euo pipefail
cd "$(dirname "$0")/../.."
work="$(realpath -m "${1:-bench/out/bridge}")"
cargo build --profile bench-fast -q -p gluemap-cli -p gluemap-python-bridge
rm -rf "$work" && mkdir -p "$work"
target/bench-fast/gluemap -q synth --scene turntable --images 26 --size 518x388 --seed 1 --out "$work/scene"
cat > "$work/pipeline.toml" <<TOML
[run]
images = "scene/images"
output = "out"
ground_truth = "scene/gt"
[view_graph]
max_neighbors = 25
[plugins]
load = ["$(realpath target/bench-fast/libgluemap_python_bridge.so)"]
[local]
backend = "python"
[local.options]
adapter = "standin-gt"
scene = "scene"
python_executable = "$(pwd)/.venv/bin/python"
TOML
GLUEMAP_BRIDGE_TIMING=1 target/bench-fast/gluemap -q --config "$work/pipeline.toml" 2> "$work/timing.log" | tail -2
grep "python bridge" "$work/timing.log" | tee "$work/stars.txt" | head -3
python3 - "$work/stars.txt" <<'PY'
import re, statistics, sys
rows = [tuple(map(float, re.findall(r"([0-9.]+) ms", l))) + (int(re.search(r"of (\d+) images", l).group(1)),) for l in open(sys.argv[1])]
total, adapter, bridge = (statistics.median(r[k] for r in rows) for k in range(3))
print(f"{len(rows)} stars (sizes {min(r[3] for r in rows)}-{max(r[3] for r in rows)} images): median total {total:.2f} ms, "
      f"adapter {adapter:.2f} ms, bridge {bridge:.3f} ms = {100 * bridge / adapter:.1f}% of the adapter's time")
PY
