"""gluemap from Python, in three steps: read a COLMAP model, run the pipeline on the bundled
example (24 rendered views of examples/turntable, exact ground truth), evaluate the result.

    pip install gluemap-*.whl        # the wheel `maturin build -m python/Cargo.toml` made
    python python/examples/quickstart.py [OUTPUT_DIR]

The last line printed is a JSON summary (what python/tests check).
"""

import json
import logging
import pathlib
import sys
import tempfile

import numpy as np

import gluemap

REPO = pathlib.Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "turntable"

# The library logs each stage (start, counts, time) to the "gluemap" logger.
logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")

# 1. A COLMAP model: cameras, images with cam_from_world poses, points (as in pycolmap).
gt = gluemap.Reconstruction(EXAMPLE / "gt")
print(gt.summary())
camera = gt.cameras[1]
print(camera, "K =", camera.calibration_matrix().tolist())
image = gt.images[1]
pose = image.cam_from_world()  # gluemap.Rigid3d: x_cam = R x_world + t
print(image.name, "centre", np.round(pose.center(), 3), "R =", np.round(pose.rotation.matrix(), 3).tolist())

# 2. The pipeline, as `gluemap --config examples/turntable/pipeline.toml`, into OUTPUT_DIR.
output = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else pathlib.Path(tempfile.mkdtemp()) / "turntable"
result = gluemap.run(EXAMPLE / "pipeline.toml", overrides=[f"run.output={output}"])
model = result.largest
print(model.summary())
stage_seconds = {s["name"]: round(s["seconds"], 2) for s in result.report["stages"]}
print("stage times (s):", stage_seconds)
xyz = model.point_array()["xyz"]
print(f"{len(xyz)} points, extent {np.round(xyz.max(axis=0) - xyz.min(axis=0), 2).tolist()}")

# 3. Relative-pose AUC against the ground truth (COLMAP's benchmark protocol).
ev = gluemap.evaluate(gt, result.models)
print(f"registered {ev['registered']} / {ev['total']}, AUC@1/3/5 "
      + " / ".join(f"{ev['auc'][t]:.1f}" for t in ("1", "3", "5")))

print(json.dumps({"output": result.output, "registered": ev["registered"], "auc": ev["auc"],
                  "points": len(xyz), "stages": list(stage_seconds)}))
