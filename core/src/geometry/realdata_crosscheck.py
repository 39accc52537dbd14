#!/usr/bin/env python3
"""Real-data cross-check of gluemap's two-view geometry against pycolmap 4.2.1.

1. pycolmap extracts SIFT and matches exhaustively (its own verification is ignored),
2. for each pair, the raw matches + keypoints + GT cameras (prior focal length set) are written as
   `DIR/<i>_<j>.pair` and verified by pycolmap.estimate_two_view_geometry (timed),
3. `cargo run -p gluemap-core --profile bench-fast --example two_view_file -- DIR` verifies the same
   pairs with gluemap; this script then compares config, inlier counts, time and the relative-pose
   error against the GT poses.

Usage: .venv/bin/python core/src/geometry/realdata_crosscheck.py SCENE NUM_IMAGES DIR [ours.txt]
(without ours.txt: steps 1-2; with it: the comparison).
"""
import os, sys, time
import numpy as np
import pycolmap

scene, n_img, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
ours_file = sys.argv[4] if len(sys.argv) > 4 else None
gt = pycolmap.Reconstruction(f"/work/shared/data/{scene}/gt")
by_name = {im.name: im for im in gt.images.values()}


def rot_err_deg(qa, qb):
    d = abs(float(np.dot(qa, qb)))
    return np.degrees(2 * np.arccos(min(1.0, d)))


def pose_err(p_rel_q, p_rel_t, im1, im2):
    gt_rel = im2.cam_from_world() * im1.cam_from_world().inverse()
    q_gt = np.array(gt_rel.rotation.quat)[[3, 0, 1, 2]]  # xyzw -> wxyz
    t_gt = np.array(gt_rel.translation)
    q = np.array(p_rel_q)
    t = np.array(p_rel_t)
    ang_t = np.degrees(np.arccos(np.clip(np.dot(t, t_gt) / np.linalg.norm(t) / np.linalg.norm(t_gt), -1, 1)))
    return rot_err_deg(q, q_gt), ang_t


db_path = f"{out}/db.db"
if ours_file is None:
    os.makedirs(out, exist_ok=True)
    img_dir = f"/work/shared/data/{scene}/images"
    names = sorted(os.listdir(img_dir))[:n_img]
    if os.path.exists(db_path):
        os.remove(db_path)
    eo = pycolmap.FeatureExtractionOptions()
    eo.num_threads = 1
    pycolmap.extract_features(db_path, img_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              extraction_options=eo)
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = 1
    pycolmap.match_exhaustive(db_path, matching_options=mo)

db = pycolmap.Database.open(db_path)
images = {im.image_id: im for im in db.read_all_images()}
ids = sorted(images)
rows = []
for a in range(len(ids)):
    for b in range(a + 1, len(ids)):
        i1, i2 = images[ids[a]], images[ids[b]]
        m = db.read_matches(i1.image_id, i2.image_id)
        if len(m) < 15:
            continue
        g1, g2 = by_name[i1.name], by_name[i2.name]
        c1, c2 = gt.cameras[g1.camera_id], gt.cameras[g2.camera_id]
        c1.has_prior_focal_length = True
        c2.has_prior_focal_length = True
        k1 = db.read_keypoints(i1.image_id)[:, :2].astype(np.float64)
        k2 = db.read_keypoints(i2.image_id)[:, :2].astype(np.float64)
        name = f"{i1.image_id:03d}_{i2.image_id:03d}"
        if ours_file is None:
            with open(f"{out}/{name}.pair", "w") as f:
                for c in (c1, c2):
                    f.write(f"{c.model.value} {c.width} {c.height} 1 " + " ".join(repr(float(p)) for p in c.params) + "\n")
                f.write(f"{len(k1)} {len(k2)} {len(m)}\n")
                f.writelines(f"{float(x)!r} {float(y)!r}\n" for x, y in k1)
                f.writelines(f"{float(x)!r} {float(y)!r}\n" for x, y in k2)
                f.writelines(f"{int(p)} {int(q)}\n" for p, q in m)
        opts = pycolmap.TwoViewGeometryOptions()
        opts.compute_relative_pose = True
        opts.ransac.random_seed = 0
        t = time.time()
        g = pycolmap.estimate_two_view_geometry(c1, k1, c2, k2, m.astype(np.uint32), opts)
        ms = (time.time() - t) * 1e3
        perr = None
        if g.cam2_from_cam1 is not None:
            q = np.array(g.cam2_from_cam1.rotation.quat)[[3, 0, 1, 2]]
            perr = pose_err(q, g.cam2_from_cam1.translation, g1, g2)
        rows.append((name, len(m), int(g.config), len(g.inlier_matches), ms, perr, g1, g2))
if ours_file is None:
    print(f"wrote {len(rows)} pairs to {out}")
    sys.exit(0)

cfg_id = {"CALIBRATED": 2, "UNCALIBRATED": 3, "PLANAR_OR_PANORAMIC": 6, "WATERMARK": 7, "DEGENERATE": 1}
ours = {}
for line in open(ours_file):
    p = line.split()
    ours[p[0]] = p
same_cfg = 0
tot_ours = tot_pyc = 0.0
rot_o, rot_p, tr_o, tr_p = [], [], [], []
print("pair        matches | pycolmap cfg inl ms | gluemap cfg inl ms | rot err° (pyc / ours)")
for name, nm, cfg, inl, ms, perr, g1, g2 in rows:
    o = ours[name]
    ocfg, oinl, oms = cfg_id.get(o[1], -1), int(o[2]), float(o[3])
    # pycolmap splits PLANAR_OR_PANORAMIC into PLANAR/PANORAMIC when it decomposes H for the pose.
    same_cfg += ocfg == cfg or (cfg in (4, 5) and ocfg == 6)
    tot_ours += oms
    tot_pyc += ms
    oerr = None
    if o[4] != "-":
        v = [float(x) for x in o[4:11]]
        oerr = pose_err(v[:4], v[4:], g1, g2)
    if perr and oerr:
        rot_p.append(perr[0]); rot_o.append(oerr[0]); tr_p.append(perr[1]); tr_o.append(oerr[1])
    fmt = lambda e: "-" if e is None else f"{e[0]:.2f}/{e[1]:.1f}"
    print(f"{name} {nm:6d} | {cfg} {inl:5d} {ms:6.1f} | {ocfg} {oinl:5d} {oms:6.1f} | {fmt(perr)}  {fmt(oerr)}")
print(f"same config {same_cfg}/{len(rows)}; total time pycolmap {tot_pyc:.0f} ms, gluemap {tot_ours:.0f} ms")
if rot_o:
    print(f"median rotation error: pycolmap {np.median(rot_p):.3f}°, gluemap {np.median(rot_o):.3f}°; "
          f"median translation-direction error: pycolmap {np.median(tr_p):.2f}°, gluemap {np.median(tr_o):.2f}°")
