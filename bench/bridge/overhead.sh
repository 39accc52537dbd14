#!/usr/bin/env bash
# Overhead of the Python bridge per star: stars of 26 images at 518 px (a 26-image `forward`
# scene, 518x392: every image a neighbour of every other, so every star has 26 images), an
# adapter through the bridge (default standin-pi3: the π³ adapter's preprocessing and
# conversion with the stand-in network; ADAPTER=standin-gt for the thin ground-truth one).
# Prints, per star, the bridge's total time, the time inside the adapter's reconstruct_star and
# the difference (dict building, the call, reading the members back, depth and confidence
# handed over without a copy), then the medians; writes them to WORK/summary.json.
#   bench/bridge/overhead.sh [WORK]        (default bench/out/bridge)
set -euo pipefail
cd "$(dirname "$0")/../.."
work="$(realpath -m "${1:-bench/out/bridge}")"
cargo build --profile bench-fast -q -p gluemap-cli -p gluemap-python-bridge
rm -rf "$work" && mkdir -p "$work"
adapter="${ADAPTER:-standin-pi3}"
target/bench-fast/gluemap -q synth --scene forward --images 26 --size 518x392 --seed 1 --out "$work/scene"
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
adapter = "$adapter"
scene = "scene"
python_executable = "$(pwd)/.venv/bin/python"
TOML
GLUEMAP_BRIDGE_TIMING=1 target/bench-fast/gluemap -q --config "$work/pipeline.toml" 2> "$work/timing.log" | tail -2
grep "python bridge" "$work/timing.log" | tee "$work/stars.txt" | head -3
python3 - "$work/stars.txt" "$adapter" "$work/summary.json" <<'PY'
import json, re, statistics, sys
rows = [tuple(map(float, re.findall(r"([0-9.]+) ms", l))) + (int(re.search(r"of (\d+) images", l).group(1)),) for l in open(sys.argv[1])]
total, adapter, bridge = (statistics.median(r[k] for r in rows) for k in range(3))
sizes = sorted({r[3] for r in rows})
print(f"{sys.argv[2]}: {len(rows)} stars (sizes {sizes[0]}-{sizes[-1]} images): median total {total:.2f} ms, "
      f"adapter {adapter:.2f} ms, bridge {bridge:.3f} ms = {100 * bridge / adapter:.3f}% of the adapter's time "
      f"(max bridge {max(r[2] for r in rows):.3f} ms)")
json.dump({"adapter": sys.argv[2], "stars": len(rows), "star_sizes": sizes, "median_total_ms": total,
           "median_adapter_ms": adapter, "median_bridge_ms": bridge, "max_bridge_ms": max(r[2] for r in rows),
           "bridge_fraction_of_adapter": bridge / adapter, "rows_ms": [list(r[:3]) for r in rows]},
          open(sys.argv[3], "w"), indent=1)
PY
