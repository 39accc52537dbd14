"""Dump every row of a COLMAP database as pycolmap 4.2.1 reads it.

Usage: db_dump.py DATABASE OUT_DIR [--swapped]

The database is never modified: its schema is read with sqlite3 in immutable mode, then a
copy is opened with pycolmap (which may migrate or switch the copy to WAL). Writes
OUT_DIR/dump.json plus one .npy file per array blob (keypoints, descriptors, matches,
inliers). Floating-point values in the JSON are IEEE-754 bit patterns (uint64 / uint32
integers) so that the comparison on the Rust side is bit-exact; NaN stays NaN.

With --swapped, every two-view geometry is also read in the swapped orientation
(read_two_view_geometry(id2, id1)).
"""
import json
import os
import shutil
import sqlite3
import sys
import tempfile
import urllib.parse

import numpy as np
import pycolmap


def bits64(a):
    if a is None:
        return None
    return np.ascontiguousarray(np.asarray(a, dtype="<f8")).reshape(-1).view("<u8").tolist()


def sensor(s):
    return [int(s.type.value), int(s.id)]


def data_id(d):
    return [int(d.sensor_id.type.value), int(d.sensor_id.id), int(d.id)]


def camera(c):
    if c is None:
        return None
    return {
        "camera_id": int(c.camera_id),
        "model": int(c.model.value),
        "width": int(c.width),
        "height": int(c.height),
        "params": bits64(c.params),
        "has_prior_focal_length": bool(c.has_prior_focal_length),
    }


def rigid(p):
    if p is None:
        return None
    x, y, z, w = (float(v) for v in p.rotation.quat)
    return {"qvec": bits64([w, x, y, z]), "tvec": bits64(p.translation)}


def save(out_dir, name, array, dtype):
    a = np.ascontiguousarray(np.asarray(array, dtype=dtype))
    np.save(os.path.join(out_dir, name), a)
    return name


def geometry(out_dir, name, g):
    return {
        "config": int(g.config.value) if hasattr(g.config, "value") else int(g.config),
        "inliers": save(out_dir, name, np.asarray(g.inlier_matches, dtype=np.uint32).reshape(-1, 2), "<u4"),
        "F": bits64(g.F),
        "E": bits64(g.E),
        "H": bits64(g.H),
        "cam2_from_cam1": rigid(g.cam2_from_cam1),
        "camera1": camera(g.camera1),
        "camera2": camera(g.camera2),
    }


def main():
    src, out_dir = sys.argv[1], sys.argv[2]
    swapped = "--swapped" in sys.argv[3:]
    os.makedirs(out_dir, exist_ok=True)

    uri = "file:" + urllib.parse.quote(os.path.abspath(src)) + "?mode=ro&immutable=1"
    with sqlite3.connect(uri, uri=True) as conn:
        schema = [list(r) for r in conn.execute("SELECT type, name, tbl_name, sql FROM sqlite_master ORDER BY rowid")]
        user_version = conn.execute("PRAGMA user_version").fetchone()[0]
        match_pairs = [r[0] for r in conn.execute("SELECT pair_id FROM matches ORDER BY pair_id")]
        tvg_table = "two_view_geometries"
        tvg_pairs = [r[0] for r in conn.execute(f"SELECT pair_id FROM {tvg_table} ORDER BY pair_id")]
    conn.close()

    tmp = tempfile.mkdtemp(prefix="db_dump_")
    try:
        copy = os.path.join(tmp, "copy.db")
        shutil.copyfile(src, copy)
        db = pycolmap.Database.open(copy)
        dump = {"schema": schema, "user_version": user_version}
        dump["counts"] = {
            k: int(getattr(db, k)())
            for k in [
                "num_cameras",
                "num_images",
                "num_rigs",
                "num_frames",
                "num_pose_priors",
                "num_keypoints",
                "num_descriptors",
                "num_matches",
                "num_inlier_matches",
                "num_matched_image_pairs",
                "num_verified_image_pairs",
            ]
        }
        dump["cameras"] = sorted((camera(c) for c in db.read_all_cameras()), key=lambda c: c["camera_id"])
        images = sorted(db.read_all_images(), key=lambda i: i.image_id)
        dump["images"] = [
            {
                "image_id": int(i.image_id),
                "name": i.name,
                "camera_id": int(i.camera_id),
                "frame_id": int(i.frame_id) if i.has_frame_id() else None,
            }
            for i in images
        ]
        rigs = []
        for r in sorted(db.read_all_rigs(), key=lambda r: r.rig_id):
            sensors = sorted(
                ([*sensor(s), rigid(p)] for s, p in r.non_ref_sensors.items()), key=lambda s: (s[0], s[1])
            )
            rigs.append({"rig_id": int(r.rig_id), "ref_sensor": sensor(r.ref_sensor_id), "sensors": sensors})
        dump["rigs"] = rigs
        dump["frames"] = [
            {"frame_id": int(f.frame_id), "rig_id": int(f.rig_id), "data_ids": sorted(data_id(d) for d in f.data_ids)}
            for f in sorted(db.read_all_frames(), key=lambda f: f.frame_id)
        ]
        dump["pose_priors"] = [
            {
                "pose_prior_id": int(p.pose_prior_id),
                "corr_data_id": data_id(p.corr_data_id),
                "position": bits64(p.position),
                # Row-major, as numpy shows the 3x3 matrix.
                "position_covariance": bits64(p.position_covariance),
                "gravity": bits64(p.gravity),
                "coordinate_system": int(p.coordinate_system.value),
            }
            for p in sorted(db.read_all_pose_priors(), key=lambda p: p.pose_prior_id)
        ]
        keypoints, descriptors = [], []
        for i in images:
            if db.exists_keypoints(i.image_id):
                k = db.read_keypoints(i.image_id)
                keypoints.append(
                    {
                        "image_id": int(i.image_id),
                        "rows": int(k.shape[0]),
                        "cols": int(k.shape[1]) if k.ndim == 2 else 0,
                        "npy": save(out_dir, f"kp_{i.image_id}.npy", k, "<f4"),
                    }
                )
            if db.exists_descriptors(i.image_id):
                d = db.read_descriptors(i.image_id)
                descriptors.append(
                    {
                        "image_id": int(i.image_id),
                        "type": int(d.type.value),
                        "rows": int(d.data.shape[0]),
                        "cols": int(d.data.shape[1]) if d.data.ndim == 2 else 0,
                        "npy": save(out_dir, f"desc_{i.image_id}.npy", d.data, "u1"),
                    }
                )
        dump["keypoints"], dump["descriptors"] = keypoints, descriptors

        matches = []
        for pair_id in match_pairs:
            id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
            assert pycolmap.image_pair_to_pair_id(id1, id2) == pair_id
            m = db.read_matches(id1, id2)
            matches.append(
                {
                    "pair_id": int(pair_id),
                    "image_id1": int(id1),
                    "image_id2": int(id2),
                    "npy": save(out_dir, f"matches_{pair_id}.npy", np.asarray(m).reshape(-1, 2), "<u4"),
                }
            )
        dump["matches"] = matches

        tvgs = []
        for pair_id in tvg_pairs:
            id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
            entry = {"pair_id": int(pair_id), "image_id1": int(id1), "image_id2": int(id2)}
            entry.update(geometry(out_dir, f"inliers_{pair_id}.npy", db.read_two_view_geometry(id1, id2)))
            if swapped:
                entry["swapped"] = geometry(out_dir, f"inliers_{pair_id}_swapped.npy", db.read_two_view_geometry(id2, id1))
            tvgs.append(entry)
        dump["two_view_geometries"] = tvgs
        db.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    with open(os.path.join(out_dir, "dump.json"), "w") as f:
        json.dump(dump, f, indent=1, sort_keys=True)
    print(json.dumps({k: v for k, v in dump["counts"].items()}))


if __name__ == "__main__":
    main()
