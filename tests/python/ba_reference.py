#!/usr/bin/env python3
"""Bundle-adjustment reference for tests/tests/ba_pycolmap.rs.

Usage: ba_reference.py MODEL SEED LOSS OUT.json

Synthesizes a small seeded problem with pycolmap (SyntheticDatasetOptions + SyntheticNoiseOptions),
dumps it, solves it with pycolmap.bundle_adjustment (Ceres; default options except the loss),
and dumps the result: {"problem": model, "ceres": model, "ceres_summary": {...}} where a model is
{"cameras": [...], "images": [...], "points": [...]}.
"""
import json
import sys
import time

import pycolmap

PARAMS = {
    "SIMPLE_RADIAL": [1280.0, 512.0, 384.0, 0.05],
    "OPENCV": [1280.0, 1270.0, 512.0, 384.0, 0.05, -0.01, 0.001, -0.0005],
    "PINHOLE": [1280.0, 1270.0, 512.0, 384.0],
}


def dump(rec):
    cams = [dict(id=int(cid), model=c.model.name, width=int(c.width), height=int(c.height),
                 params=[float(v) for v in c.params]) for cid, c in rec.cameras.items()]
    images = []
    for iid, im in rec.images.items():
        pose = im.cam_from_world()
        x, y, z, w = [float(v) for v in pose.rotation.quat]
        pts = [[float(p.xy[0]), float(p.xy[1]), int(p.point3D_id) if p.has_point3D() else -1] for p in im.points2D]
        images.append(dict(id=int(iid), camera_id=int(im.camera_id), q=[w, x, y, z],
                           t=[float(v) for v in pose.translation], points2d=pts))
    points = [dict(id=int(pid), xyz=[float(v) for v in p.xyz],
                   track=[[int(e.image_id), int(e.point2D_idx)] for e in p.track.elements])
              for pid, p in rec.points3D.items()]
    return dict(cameras=cams, images=images, points=points)


def main():
    model, seed, loss, out = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
    pycolmap.set_random_seed(seed)
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs = 8
    o.num_cameras_per_rig = 1
    o.num_frames_per_rig = 1
    o.num_points3D = 150
    o.num_points2D_without_point3D = 0
    o.camera_model_id = getattr(pycolmap.CameraModelId, model)
    o.camera_params = PARAMS[model]
    rec = pycolmap.synthesize_dataset(o)
    n = pycolmap.SyntheticNoiseOptions()
    n.point2D_stddev = 0.5
    n.point3D_stddev = 0.05
    n.rig_from_world_translation_stddev = 0.01
    n.rig_from_world_rotation_stddev = 0.5
    pycolmap.synthesize_noise(n, rec)
    problem = dump(rec)
    opts = pycolmap.BundleAdjustmentOptions()
    opts.print_summary = False
    opts.ceres.loss_function_type = getattr(pycolmap.LossFunctionType, loss.upper())
    t = time.perf_counter()
    pycolmap.bundle_adjustment(rec, opts)
    dt = time.perf_counter() - t
    with open(out, "w") as f:
        json.dump(dict(problem=problem, ceres=dump(rec), ceres_summary=dict(time_s=dt)), f)


if __name__ == "__main__":
    main()
