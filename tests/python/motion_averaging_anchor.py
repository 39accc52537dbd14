"""Anchor: COLMAP's rotation averaging (pycolmap `run_rotation_averaging`) vs ours, on identical
relative rotations.

Usage: motion_averaging_anchor.py DIR [--json]
(DIR written by `motion_averaging_bench --anchor-dir DIR` or tests/tests/motion_averaging_pycolmap.rs;
--json prints one JSON object instead of the table).

pycolmap gets one edge per unordered pair (`pairs.txt`, the star edge of highest overlap, as
the official GLUEMAP code does, reference-notes.md §11.1) with `num_matches = max(int(1000 o), 1)`,
`max_rotation_error_deg = 5`, Geman-McClure weights (the reference's options) and 4.2.1's other
defaults. Ours ran in Rust on the same edges (`ours_pairs.txt`) and on all star edges
(`ours_all.txt`). Every estimate is aligned to the ground truth by the chordal L2 mean of
R_gt,i^T R_est,i and scored by the median / 90th percentile of the per-image angle; images that a
method did not register count as 180 degrees.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
import pycolmap


def quat_to_matrix(w, x, y, z):
    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def read_rotations(path):
    out = {}
    for line in Path(path).read_text().splitlines():
        f = line.split()
        out[int(f[0])] = quat_to_matrix(*map(float, f[1:5]))
    return out


def score(gt, est):
    common = [i for i in gt if i in est]
    if not common:
        return 180.0, 180.0, 0
    m = sum(gt[i].T @ est[i] for i in common)
    u, _, vt = np.linalg.svd(m)
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    g = u @ d @ vt
    errs = []
    for i in gt:
        if i not in est:
            errs.append(180.0)
            continue
        r = gt[i].T @ est[i] @ g.T
        errs.append(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))
    errs = np.array(errs)
    return float(np.median(errs)), float(np.percentile(errs, 90)), len(common)


def run_pycolmap(gt, pairs):
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.SIMPLE_PINHOLE, 800.0, 1024, 768)
    rec.add_camera(cam)
    rig = pycolmap.Rig(rig_id=1)
    rig.add_ref_sensor(cam.sensor_id)
    rec.add_rig(rig)
    for i in sorted(gt):
        frame = pycolmap.Frame(frame_id=i, rig_id=1)
        im = pycolmap.Image(name=f"{i}.jpg", camera_id=1, image_id=i)
        frame.add_data_id(im.data_id)
        rec.add_frame(frame)
        im.frame_id = i
        rec.add_image(im)
    pg = pycolmap.PoseGraph()
    for line in Path(pairs).read_text().splitlines():
        f = line.split()
        i, j = int(f[0]), int(f[1])
        w, x, y, z, o = map(float, f[2:7])
        rot = pycolmap.Rotation3d(quat_to_matrix(w, x, y, z))
        e = pycolmap.PoseGraphEdge(pycolmap.Rigid3d(rot, np.zeros(3)))
        e.num_matches = max(int(1000 * o), 1)
        pg.add_edge(i, j, e)
    opts = pycolmap.RotationEstimatorOptions()
    opts.max_rotation_error_deg = 5.0
    opts.weight_type = pycolmap.RotationWeightType.GEMAN_MCCLURE
    t = time.perf_counter()
    ok = pycolmap.run_rotation_averaging(opts, pg, rec, [])
    secs = time.perf_counter() - t
    est = {}
    for i in sorted(gt):
        frame = rec.frames[i]
        if ok and frame.has_pose():
            est[i] = frame.rig_from_world.rotation.matrix()
    return est, secs, pg.num_edges


def main():
    d = Path(sys.argv[1])
    gt = read_rotations(d / "gt.txt")
    est, secs, n_edges = run_pycolmap(gt, d / "pairs.txt")
    timing = {l.split()[0]: l.split()[1:] for l in (d / "ours_timing.txt").read_text().splitlines()}
    rows = [("pycolmap 4.2.1 run_rotation_averaging (pair edges)", est, secs, n_edges)]
    for name, label in [("pairs", "gluemap (same pair edges)"), ("all", "gluemap (all star edges)")]:
        t = timing[name]
        rows.append((label, read_rotations(d / f"ours_{name}.txt"), float(t[0]), int(t[1])))
    results = []
    for label, e, s, n in rows:
        med, p90, reg = score(gt, e)
        results.append({"method": label, "edges": n, "registered": reg, "median_deg": med, "p90_deg": p90, "seconds": s})
    if "--json" in sys.argv[2:]:
        print(json.dumps({"images": len(gt), "results": results}))
        return
    print(f"images: {len(gt)}")
    print("| method | edges | registered | median error (deg) | p90 error (deg) | time (s) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in results:
        print(f"| {r['method']} | {r['edges']} | {r['registered']} | {r['median_deg']:.4f} | {r['p90_deg']:.4f} | {r['seconds']:.3f} |")


if __name__ == "__main__":
    main()
