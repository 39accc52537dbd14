#!/usr/bin/env python3
"""`gluemap export --format undistorted` against pycolmap 4.2.1's `undistort_images` (COLMAP's
image_undistorter) on the same model, same run: undistorted camera sizes and parameters, and
the undistorted images (mean / max absolute difference, 8-bit).

The model is given (e.g. a `gluemap --config` output) and re-used with other camera models:
each variant replaces camera 1 by SIMPLE_RADIAL / RADIAL / OPENCV / OPENCV_FISHEYE with the
same focal length and principal point and fixed distortion coefficients (the images are the
same; only the geometry of the undistortion is compared).

    .venv/bin/python bench/export/undistort_vs_pycolmap.py --model OUT/sparse/0 --images IMAGES \
        --gluemap target/bench-fast/gluemap --work /tmp/undistort --out bench/export

Needs pycolmap 4.2.1, numpy and pillow in the venv (`.venv/bin/pip install pillow`).
"""
import argparse
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pycolmap
from PIL import Image

VARIANTS = {
    "as-is": None,
    "simple_radial_k-0.08": ("SIMPLE_RADIAL", lambda f, cx, cy: [f, cx, cy, -0.08]),
    "radial_k0.05_-0.01": ("RADIAL", lambda f, cx, cy: [f, cx, cy, 0.05, -0.01]),
    "opencv": ("OPENCV", lambda f, cx, cy: [f, 1.02 * f, cx, cy, -0.06, 0.01, 0.001, -0.0005]),
    "opencv_fisheye": ("OPENCV_FISHEYE", lambda f, cx, cy: [f, f, cx, cy, 0.02, -0.005, 0.001, 0.0]),
}


def variant_model(src: Path, dst: Path, spec):
    rec = pycolmap.Reconstruction(str(src))
    if spec is not None:
        model, params = spec
        for cam in rec.cameras.values():
            f = cam.mean_focal_length()
            cx, cy = cam.principal_point_x, cam.principal_point_y
            cam.model = pycolmap.CameraModelId.__members__[model]
            cam.params = params(f, cx, cy)
    dst.mkdir(parents=True, exist_ok=True)
    rec.write(str(dst))
    return rec


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True, type=Path)
    ap.add_argument("--images", required=True, type=Path)
    ap.add_argument("--gluemap", required=True)
    ap.add_argument("--work", required=True, type=Path)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    rows = []
    for name, spec in VARIANTS.items():
        w = a.work / name
        shutil.rmtree(w, ignore_errors=True)
        rec = variant_model(a.model, w / "model", spec)
        pycolmap.undistort_images(str(w / "colmap"), str(w / "model"), str(a.images))
        subprocess.run([a.gluemap, "-q", "export", "--input", str(w / "model"), "--format", "undistorted",
                        "--output", str(w / "gluemap"), "--images", str(a.images)], check=True)
        ref = pycolmap.Reconstruction(str(w / "colmap" / "sparse"))
        ours = pycolmap.Reconstruction(str(w / "gluemap" / "sparse"))
        for cid, rc in ref.cameras.items():
            oc = ours.cameras[cid]
            diffs = []
            for im in rec.images.values():
                if not im.has_pose:
                    continue
                r = np.asarray(Image.open(w / "colmap" / "images" / im.name), dtype=np.float64)
                o = np.asarray(Image.open(w / "gluemap" / "images" / im.name), dtype=np.float64)
                if r.shape != o.shape:
                    diffs.append((float("nan"), float("nan")))
                    continue
                d = np.abs(r - o)
                diffs.append((d.mean(), d.max()))
            row = {
                "variant": name,
                "distorted": rec.cameras[cid].model.name,
                "colmap_size": [rc.width, rc.height],
                "gluemap_size": [oc.width, oc.height],
                "size_equal": (rc.width, rc.height) == (oc.width, oc.height),
                "max_param_diff": float(np.max(np.abs(np.asarray(rc.params) - np.asarray(oc.params)))),
                "image_mean_abs_diff": float(np.mean([d[0] for d in diffs])),
                "image_max_abs_diff": float(np.max([d[1] for d in diffs])),
                "images": len(diffs),
            }
            rows.append(row)
            print(json.dumps(row))
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "undistort_vs_pycolmap.json").write_text(json.dumps(rows, indent=1) + "\n")
        lines = ["| variant | distorted model | COLMAP size | gluemap size | equal | max param diff | image mean / max abs diff (8-bit) |",
                 "|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['variant']} | {r['distorted']} | {r['colmap_size'][0]}×{r['colmap_size'][1]} | "
                         f"{r['gluemap_size'][0]}×{r['gluemap_size'][1]} | {'yes' if r['size_equal'] else 'NO'} | "
                         f"{r['max_param_diff']:.2e} | {r['image_mean_abs_diff']:.3f} / {r['image_max_abs_diff']:.0f} |")
        (a.out / "undistort_vs_pycolmap.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
