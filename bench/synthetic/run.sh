#!/usr/bin/env bash
# Calibration of the synthetic backend's presets and the 10,000-image large-graph run.
# Usage: bench/synthetic/run.sh   (from the repository root; writes bench/synthetic/results/)
set -euo pipefail
out=bench/synthetic/results
mkdir -p "$out"
nice -n 19 cargo build -p gluemap-synthetic --profile bench-fast --examples
bin=target/bench-fast/examples
"$bin/calibrate" --images 60 --seeds 3 | tee "$out/calibration.txt"
"$bin/calibrate" --images 60 --seeds 3 --preset exact | tail -1 | tee -a "$out/calibration.txt"
for n in 1000 10000; do
  /usr/bin/time -v "$bin/large_graph" --kind street --images "$n" 2>&1 | tee "$out/large_street_$n.txt" \
    | grep -E "street|scene |peak|largest|rotation|on-demand|Maximum resident|Elapsed"
done
for s in 1 2; do "$bin/large_graph" --kind street --images 10000 --seed "$s" | tee "$out/large_street_10000_seed$s.txt"; done
"$bin/large_graph" --kind street --images 10000 --preset exact | tee "$out/large_street_10000_exact.txt"
# The paper's spanning-tree start of the star scales, for comparison with the default (unit).
"$bin/large_graph" --kind street --images 10000 --similarity-init tree | tee "$out/large_street_10000_tree.txt"
# Motion averaging + augmented bundle adjustment (virtual tracks from 128-px star depth).
/usr/bin/time -v "$bin/large_graph" --kind street --images 10000 --augmented-ba 128 2>&1 \
  | tee "$out/large_street_10000_augmented.txt" | grep -E "augmented|Maximum resident|Elapsed"
# Virtual tracks alone: their weight (default 0.01, the paper's 1) does not change the optimum.
for w in 1 0.01; do
  /usr/bin/time -v "$bin/large_graph" --kind street --images 1000 --augmented-ba 128 --virtual-weight "$w" 2>&1 \
    | tee "$out/large_street_1000_augmented_w$w.txt" | grep -E "augmented: refined|Maximum resident"
done
"$bin/large_graph" --kind courtyard --images 2000 | tee "$out/large_courtyard_2000.txt"
"$bin/large_graph" --kind street --images 1000 --preset exact | tee "$out/large_street_1000_exact.txt"
