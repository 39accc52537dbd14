#!/usr/bin/env python3
"""What the SIFT tracks of each synthetic scene can say about the poses (issue #12: why the
SIFT-only refinement loses to the stars on room and apartment).

Per scene kind, on the shared database of `run.py` (`<work>/<kind>/base/database.db`, same
features and verified pairs as every row of results.md):

1. **Matches against the truth.** For every verified pair, the Sampson distance of each inlier
   match to the ground-truth epipolar geometry (GT poses and intrinsics, keypoints undistorted
   through the GT camera, distance in pixels at the GT focal length). Reported: the fraction of
   inlier matches within 2 px, the pairs where at least half of them are, and the pairs with at
   least 15 such matches (COLMAP's minimum for a pair) with the connected components they form.
2. **The SIFT-only refinement from exact poses.** The `sift` variant (tracks.use = ["sift"]) with
   the `exact` backend preset, seed 0: its coarse model is the ground truth up to a similarity, so
   whatever the refinement loses is lost to the SIFT data, not to the stars.
3. **Which poses the SIFT data prefer.** The database's matches triangulated (pycolmap
   `triangulate_points`, poses and intrinsics fixed) once at the refined poses and once at the
   ground-truth poses of the same images (the largest refined model): observations kept and
   their mean reprojection error. If the truth explains no more observations, at no lower
   error, than the refined model, no refinement from SIFT alone can keep the truth.

Usage (after run.py has rendered the scenes and made the base databases in --work):

    .venv/bin/python bench/hybrid/sift_evidence.py --gluemap target/bench-fast/gluemap \
        --kinds room,apartment,courtyard,street,turntable --work /tmp/hybrid --out bench/hybrid

Writes OUT/sift_evidence.json (every number) and OUT/sift_evidence.md (the table).
"""

import argparse
import json
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pycolmap

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from run import evaluate, log, run  # noqa: E402  (bench/hybrid/run.py)

PAIR_ID_FACTOR = 2147483647
CONSISTENT_PX = 2.0
MIN_PAIR_MATCHES = 15


def gt_poses(gt):
    rec = pycolmap.Reconstruction(str(gt))
    return rec, {im.name: im for im in rec.images.values()}


def normalized(camera, xy):
    """Keypoints (COLMAP pixels) → normalized image coordinates through `camera`."""
    return np.array([camera.cam_from_img(p) for p in xy])


def match_consistency(db, gt):
    rec, by_name = gt_poses(gt)
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    names = dict(con.execute("select image_id, name from images"))
    keypoints = {
        iid: np.frombuffer(d, np.float32).reshape(r, c)[:, :2].astype(float)
        for iid, r, c, d in con.execute("select image_id, rows, cols, data from keypoints")
    }
    total = consistent = 0
    pairs = half = 0
    strong = []
    for pair_id, r, c, d in con.execute("select pair_id, rows, cols, data from two_view_geometries where rows > 0"):
        i2 = pair_id % PAIR_ID_FACTOR
        i1 = (pair_id - i2) // PAIR_ID_FACTOR
        m = np.frombuffer(d, np.uint32).reshape(r, c)
        a, b = by_name[names[i1]], by_name[names[i2]]
        cam_a, cam_b = rec.cameras[a.camera_id], rec.cameras[b.camera_id]
        pa, pb = a.cam_from_world(), b.cam_from_world()
        rel = pb * pa.inverse()
        R, t = rel.rotation.matrix(), rel.translation
        E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
        xa = np.c_[normalized(cam_a, keypoints[i1][m[:, 0]]), np.ones(r)]
        xb = np.c_[normalized(cam_b, keypoints[i2][m[:, 1]]), np.ones(r)]
        ex, etx = xa @ E.T, xb @ E
        sampson = np.abs(np.sum(xb * ex, 1)) / np.sqrt(ex[:, 0] ** 2 + ex[:, 1] ** 2 + etx[:, 0] ** 2 + etx[:, 1] ** 2)
        focal = 0.5 * (cam_a.mean_focal_length() + cam_b.mean_focal_length())
        ok = int(np.sum(sampson * focal < CONSISTENT_PX))
        total += r
        consistent += ok
        pairs += 1
        half += ok >= 0.5 * r
        if ok >= MIN_PAIR_MATCHES:
            strong.append((i1, i2))
    parent = {iid: iid for iid in names}

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for i1, i2 in strong:
        parent[find(i1)] = find(i2)
    sizes = {}
    for iid in names:
        sizes[find(iid)] = sizes.get(find(iid), 0) + 1
    return dict(
        verified_pairs=pairs,
        inlier_matches=total,
        consistent_fraction=consistent / max(total, 1),
        pairs_mostly_consistent=half,
        pairs_with_15_consistent=len(strong),
        components_of_those=sorted(sizes.values(), reverse=True),
    )


def triangulated(rec, db, images):
    """Observations and mean reprojection error of the database's matches at `rec`'s fixed poses."""
    with tempfile.TemporaryDirectory() as out:
        tri = pycolmap.triangulate_points(rec, str(db), str(images), out, clear_points=True, refine_intrinsics=False)
    errors = []
    for p in tri.points3D.values():
        for el in p.track.elements:
            im = tri.images[el.image_id]
            xy = tri.cameras[im.camera_id].img_from_cam(im.cam_from_world() * p.xyz)
            errors.append(float(np.linalg.norm(xy - im.points2D[el.point2D_idx].xy)))
    return dict(images=tri.num_reg_images(), points=len(tri.points3D), observations=len(errors),
                mean_error_px=float(np.mean(errors)) if errors else None)


def at_gt_poses(model, gt):
    """`model` with every image moved to its ground-truth pose and the GT focal length and
    principal point (distortion 0, as the renderer's PINHOLE cameras)."""
    rec = pycolmap.Reconstruction(str(model))
    gt_rec, by_name = gt_poses(gt)
    for cam in rec.cameras.values():
        g = next(iter(gt_rec.cameras.values()))
        f, cx, cy = g.mean_focal_length(), g.principal_point_x, g.principal_point_y
        if cam.model.name == "SIMPLE_RADIAL":
            cam.params = np.array([f, cx, cy, 0.0])
        elif cam.model.name == "PINHOLE":
            cam.params = np.array([f, f, cx, cy])
    for im in rec.images.values():
        rec.frames[im.frame_id].rig_from_world = by_name[im.name].cam_from_world()
    return rec


def largest_model(sparse):
    models = [d for d in sorted(Path(sparse).iterdir()) if d.name.isdigit()]
    return max(models, key=lambda d: pycolmap.Reconstruction(str(d)).num_reg_images())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gluemap", default="target/bench-fast/gluemap")
    ap.add_argument("--kinds", default="room,apartment,courtyard,street,turntable")
    ap.add_argument("--work", default="/tmp/hybrid")
    ap.add_argument("--out", default=str(HERE))
    a = ap.parse_args()
    gluemap = Path(a.gluemap).resolve()
    work = Path(a.work)
    rows = []
    for kind in a.kinds.split(","):
        scene, base = work / kind / "scene", work / kind / "base"
        if not (base / "database.db").exists():
            sys.exit(f"{base / 'database.db'} is missing: run bench/hybrid/run.py --kinds {kind} --work {work} first")
        row = dict(kind=kind, matches=match_consistency(base / "database.db", scene / "gt"))
        out = work / kind / "evidence_exact_s0"
        cfg = work / kind / "evidence_exact_s0.toml"
        cfg.write_text(
            f'[run]\ndatabase = "{base / "database.db"}"\noutput = "{out}"\nground_truth = "{scene / "gt"}"\n'
            f'[local]\nbackend = "synthetic"\ntracker = "synthetic"\n[local.options]\nscene = "{scene}"\n'
            f'preset = "exact"\nseed = 0\n[local.tracker_options]\nseed = 0\n'
            f'[tracks]\nuse = ["sift"]\n'
        )
        run([gluemap, "--config", cfg, "-q"])
        row["stars_eval"] = evaluate(gluemap, scene / "gt", out / "sparse" / "coarse")
        row["sift_eval"] = evaluate(gluemap, scene / "gt", out / "sparse")
        model = largest_model(out / "sparse")
        row["largest_model_eval"] = evaluate(gluemap, scene / "gt", model)
        row["at_refined_poses"] = triangulated(pycolmap.Reconstruction(str(model)), out / "database.db", scene / "images")
        row["at_gt_poses"] = triangulated(at_gt_poses(model, scene / "gt"), out / "database.db", scene / "images")
        log(kind, json.dumps(row)[:400])
        rows.append(row)
    out_dir = Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "sift_evidence.json").write_text(json.dumps({"args": vars(a), "rows": rows}, indent=1))
    write_table(rows, out_dir / "sift_evidence.md", a)


def write_table(rows, path, a):
    lines = [
        "# What the SIFT tracks say about the poses",
        "",
        f"`bench/hybrid/sift_evidence.py --kinds {a.kinds}` (raw: sift_evidence.json). Database: run.py's shared one per scene.",
        "",
        f"Matches: verified pairs, inlier matches within {CONSISTENT_PX:g} px (Sampson) of the true epipolar geometry, "
        f"pairs where at least half are, pairs with ≥ {MIN_PAIR_MATCHES} such matches and the components they form.",
        "Refinement: the `sift` variant from `exact` stars (seed 0), AUC@1 / AUC@5; rotation RMSE after a Sim3 "
        "alignment of its largest model. Triangulated: the database's matches at the refined poses and at the true "
        "poses of the same images (poses fixed), observations kept and mean error.",
        "",
        "| scene | verified pairs | consistent matches | pairs ≥ 50 % consistent | pairs ≥ 15 consistent (components) "
        "| stars AUC@1/5 | sift AUC@1/5 | rotation RMSE | observations at refined / true poses | mean error (px) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        m, s, f = r["matches"], r["stars_eval"]["auc"], r["sift_eval"]["auc"]
        ate = (r["largest_model_eval"] or {}).get("ate") or {}
        rot = ate.get("rotation_rmse_deg")
        refined, truth = r["at_refined_poses"], r["at_gt_poses"]
        comps = m["components_of_those"]
        comp_text = f"{len(comps)}: " + ", ".join(map(str, comps[:4])) + (" …" if len(comps) > 4 else "")
        lines.append(
            f"| {r['kind']} | {m['verified_pairs']} | {100 * m['consistent_fraction']:.0f} % of {m['inlier_matches']} "
            f"| {m['pairs_mostly_consistent']} | {m['pairs_with_15_consistent']} ({comp_text}) "
            f"| {s['1']:.1f} / {s['5']:.1f} | {f['1']:.1f} / {f['5']:.1f} | "
            + (f"{rot:.2f}°" if rot is not None else "–")
            + f" | {refined['observations']} / {truth['observations']} "
            f"| {refined['mean_error_px']:.3f} / {truth['mean_error_px']:.3f} |"
        )
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
