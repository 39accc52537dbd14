#!/usr/bin/env python3
"""pycolmap side of the sparse-model IO cross-checks (tests/tests/colmap_model_roundtrip.rs).

Usage: model_pycolmap.py JOBS.json

JOBS.json is a list of jobs, each a list ``[op, args...]``:

  ["dump", model_dir, out_json]
      pycolmap reads model_dir (binary if cameras.bin exists, else text) and dumps it.
  ["convert", model_dir, out_bin_dir, out_txt_dir, out_json]
      reads model_dir, dumps it, and writes it with write_binary and write_text.
  ["synth", out_json, out_bin_dir, out_txt_dir]
      builds the synthetic model that uses every camera model (see synth()), dumps the
      in-memory model (including its unregistered frame and images) and writes it.
  ["ply", model_dir, out_ply]
      reads model_dir and writes export_PLY.

Dump format (JSON; every float as the integer of its IEEE-754 bits so comparisons are
exact; lists sorted by id; poses as [qw, qx, qy, qz, tx, ty, tz]):

  cameras:  {id, model, width, height, params}
  rigs:     {id, ref: [type, id], sensors: [[type, id, pose | null]]}   sensors sorted by (type, id)
  frames:   {id, rig, pose | null, data: [[type, sensor_id, data_id]]} data sorted
  images:   {id, name, camera, frame, pose | null, points2d: [[x, y, point3D_id | -1]]}
  points3d: {id, xyz, color, error, track: [[image_id, point2D_idx]]}
"""

import json
import os
import struct
import sys

import numpy as np
import pycolmap

ALL_MODELS = [
    "SIMPLE_PINHOLE",
    "PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "OPENCV",
    "OPENCV_FISHEYE",
    "FULL_OPENCV",
    "SIMPLE_RADIAL_FISHEYE",
    "RADIAL_FISHEYE",
    "THIN_PRISM_FISHEYE",
]


def bits(v):
    return struct.unpack("<Q", struct.pack("<d", float(v)))[0]


def pose_bits(p):
    q = p.rotation.quat  # x y z w
    t = p.translation
    return [bits(q[3]), bits(q[0]), bits(q[1]), bits(q[2]), bits(t[0]), bits(t[1]), bits(t[2])]


def sensor_key(s):
    return (int(s.type.value), int(s.id))


def dump(rec):
    cameras = []
    for cid in sorted(rec.cameras):
        c = rec.cameras[cid]
        cameras.append(
            {"id": cid, "model": c.model.name, "width": int(c.width), "height": int(c.height), "params": [bits(v) for v in c.params]}
        )
    rigs = []
    for rid in sorted(rec.rigs):
        r = rec.rigs[rid]
        sensors = []
        for s, p in sorted(r.non_ref_sensors.items(), key=lambda kv: sensor_key(kv[0])):
            sensors.append([s.type.name, int(s.id), None if p is None else pose_bits(p)])
        rigs.append({"id": rid, "ref": [r.ref_sensor_id.type.name, int(r.ref_sensor_id.id)], "sensors": sensors})
    frames = []
    for fid in sorted(rec.frames):
        f = rec.frames[fid]
        data = sorted(((int(d.sensor_id.type.value), int(d.sensor_id.id), int(d.id)), d.sensor_id.type.name) for d in f.data_ids)
        frames.append(
            {
                "id": fid,
                "rig": int(f.rig_id),
                "pose": pose_bits(f.rig_from_world) if f.has_pose() else None,
                "data": [[name, k[1], k[2]] for k, name in data],
            }
        )
    images = []
    for iid in sorted(rec.images):
        im = rec.images[iid]
        pts = []
        for p in im.points2D:
            pts.append([bits(p.xy[0]), bits(p.xy[1]), int(p.point3D_id) if p.has_point3D() else -1])
        images.append(
            {
                "id": iid,
                "name": im.name,
                "camera": int(im.camera_id),
                "frame": int(im.frame_id),
                "pose": pose_bits(im.cam_from_world()) if im.has_pose else None,
                "points2d": pts,
            }
        )
    points3d = []
    for pid in sorted(rec.points3D):
        p = rec.points3D[pid]
        points3d.append(
            {
                "id": int(pid),
                "xyz": [bits(v) for v in p.xyz],
                "color": [int(v) for v in p.color],
                "error": bits(p.error),
                "track": [[int(e.image_id), int(e.point2D_idx)] for e in p.track.elements],
            }
        )
    return {"cameras": cameras, "rigs": rigs, "frames": frames, "images": images, "points3d": points3d}


def write_json(path, obj):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(obj, f)


def synth():
    """5 rigs × 2 cameras (10 cameras, one per supported model, non-trivial sensor_from_rig),
    3 frames per rig, 40 points; one frame deregistered (its 2 images stay unregistered);
    one image in a subdirectory, varied colors, an unknown error (-1) and a point with an
    empty track."""
    pycolmap.set_random_seed(12345)
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs = 5
    o.num_cameras_per_rig = 2
    o.num_frames_per_rig = 3
    o.num_points3D = 40
    o.num_points2D_without_point3D = 3
    rec = pycolmap.synthesize_dataset(o)
    rng = np.random.default_rng(7)
    for k, (cid, model) in enumerate(zip(sorted(rec.cameras), ALL_MODELS)):
        cam = rec.camera(cid)
        width, height = 640 + 64 * k, 480 + 16 * k
        proto = pycolmap.Camera.create_from_model_name(cid, model, 500.0 + 12.345678901 * k, width, height)
        params = np.array(proto.params, dtype=np.float64)
        for i in proto.focal_length_idxs():
            params[i] *= 1.0 + 0.01 * rng.standard_normal()
        for i in proto.principal_point_idxs():
            params[i] += rng.standard_normal()
        for i in proto.extra_params_idxs():
            params[i] = 0.01 * rng.standard_normal()
        cam.model = getattr(pycolmap.CameraModelId, model)
        cam.width = width
        cam.height = height
        cam.params = params
        assert cam.verify_params(), model
    first = sorted(rec.images)[0]
    rec.image(first).name = "sub/dir/" + rec.image(first).name
    for n, pid in enumerate(sorted(rec.points3D)):
        p = rec.point3D(pid)
        p.color = np.array([(37 * n) % 256, (91 * n) % 256, 255 - n], dtype=np.uint8)
        if n == 3:
            p.error = -1.0
    rec.add_point3D(np.array([0.25, -1.5, 1e-7]), pycolmap.Track(), np.array([255, 0, 128], dtype=np.uint8))
    rec.deregister_frame(sorted(rec.frames)[-2])
    return rec


def main():
    with open(sys.argv[1]) as f:
        jobs = json.load(f)
    for job in jobs:
        op, args = job[0], job[1:]
        if op == "dump":
            write_json(args[1], dump(pycolmap.Reconstruction(args[0])))
        elif op == "convert":
            rec = pycolmap.Reconstruction(args[0])
            write_json(args[3], dump(rec))
            for d in args[1:3]:
                os.makedirs(d, exist_ok=True)
            rec.write_binary(args[1])
            rec.write_text(args[2])
        elif op == "synth":
            rec = synth()
            write_json(args[0], dump(rec))
            for d in args[1:3]:
                os.makedirs(d, exist_ok=True)
            rec.write_binary(args[1])
            rec.write_text(args[2])
        elif op == "ply":
            pycolmap.Reconstruction(args[0]).export_PLY(args[1])
        else:
            raise SystemExit(f"unknown op {op}")


if __name__ == "__main__":
    main()
