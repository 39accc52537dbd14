#!/usr/bin/env bash
# Sparse-model IO benchmark: 2,000 images, 1,000,000 points, binary; gluemap vs pycolmap.
#   bench/model_io/run.sh                 (release profile)
#   PROFILE=bench-fast bench/model_io/run.sh   (faster to build, for development)
# Env: MODEL_IO_BENCH_DIR (work dir, default /tmp/gluemap_model_io_bench; the generated
# model is kept there and reused), GLUEMAP_PYTHON (default .venv/bin/python), REPEAT (3).
set -euo pipefail
cd "$(dirname "$0")/../.."
PROFILE=${PROFILE:-release}
WORK=${MODEL_IO_BENCH_DIR:-/tmp/gluemap_model_io_bench}
PY=${GLUEMAP_PYTHON:-.venv/bin/python}
cargo build --profile "$PROFILE" -p gluemap-interop --example model_io_bench
BIN="target/$PROFILE/examples/model_io_bench"
mkdir -p "$WORK"
if [ ! -f "$WORK/model/points3D.bin" ]; then
  "$BIN" gen "$WORK/model" --images 2000 --points 1000000 --track 5 --extra 500
fi
"$PY" bench/model_io/bench.py --model "$WORK/model" --ours "$BIN" --work "$WORK" --repeat "${REPEAT:-3}"
