#!/usr/bin/env python3
"""Independent reference for gluemap's pose evaluation (numpy only).

Usage: eval_reference.py GT_MODEL_DIR EST_MODEL_DIR [--thresholds 1,3,5,30]

Reads the poses of two COLMAP text models (``images.txt`` only: ``IMAGE_ID QW QX QY QZ TX TY
TZ CAMERA_ID NAME`` followed by a POINTS2D line; the models must use trivial one-camera rigs,
so an image's pose is its cam_from_world; images absent from ``images.txt`` are unregistered)
and prints, as JSON, the relative-pose AUCs of the three protocols and the ATE.

Written from the protocol definitions, not from the Rust code:

colmap      all unordered pairs i < j of GT images (sorted by name); relative pose j_from_i;
            error = max(rotation angle of R_rel_est R_rel_gt^T, angle between the translation
            directions); a pair with an image missing from the estimate scores 180; a GT
            baseline that is zero (|t_rel| <= 1e-10 max(|t_i|, |t_j|)) scores translation 0,
            an estimated zero baseline (GT non-zero) 180. AUC@t = COLMAP's benchmark
            compute_auc (benchmark/reconstruction/evaluation/utils.py, min_error = 0):
            trapezoidal rule over the points (0, 0), (e_k, (k+1)/n) of the sorted errors up to
            t, continued flat to t, divided by t, in percent.
colmap-step the same errors; AUC@t = (1/t) * integral over [0, t] of the recall step
            function, in percent.
vggt        VGGT's evaluation/test_co3d.py: pairs i1 < i2 of images registered in both;
            relative pose T_i1 T_i2^-1; rotation via quaternions with the 1e-15 clamp;
            translation angle with (|t| + 1e-15) normalisation, squared dot product and
            min(theta, |180 - theta|); calculate_auc_np's 1-degree histogram.
gluemap-ref GLUEMAP benchmark/evaluate.py (reference-notes.md section 24): images in both,
            all ordered pairs including i = j; R_rel = R_j R_i^T, t_rel = R_j (c_i - c_j)
            normalised (zero if norm < 1e-10); rotation acos(1 - |dR|_F^2 / 4), translation
            acos(1 - |dt|^2 / 2) (the rotation error of (j, i) is the one of (i, j): equal
            in exact arithmetic, and the trapezoidal AUC jumps at ties); AUC by the
            trapezoidal rule over [0] + {e <= t} + [t] with right-sided recall.
ATE         Umeyama Sim(3) of estimated centres onto GT centres (images in both), position
            error RMSE/mean/median, rotation error after alignment RMSE/mean/median (deg).
"""

import argparse
import json
import math
import sys

import numpy as np


def quat_to_rotmat(q):
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def read_poses(model_dir):
    """name -> (R, t) of cam_from_world, from images.txt."""
    poses = {}
    with open(f"{model_dir}/images.txt") as f:
        lines = f.read().split("\n")
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        if not line or line.startswith("#"):
            i += 1
            continue
        e = line.split()
        q = [float(v) for v in e[1:5]]
        t = np.array([float(v) for v in e[5:8]])
        name = e[9]
        if name in poses:
            sys.exit(f"{model_dir}/images.txt: duplicate image name {name}")
        poses[name] = (quat_to_rotmat(q), t)
        i += 2  # the POINTS2D line, possibly empty
    return poses


# ---------------------------------------------------------------- angles


def rot_angle_deg(ra, rb):
    """Geodesic angle between two rotation matrices, atan2(sin, cos) of ra^T rb."""
    m = ra.T @ rb
    cos = (np.trace(m) - 1.0) / 2.0
    skew = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    sin = np.linalg.norm(skew) / 2.0
    return math.degrees(math.atan2(sin, cos))


def dir_angle_deg(a, b):
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


# ---------------------------------------------------------------- colmap


def colmap_errors(gt, est):
    names = sorted(gt)
    out = []
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            i, j = names[a], names[b]
            if i not in est or j not in est:
                out.append((180.0, 180.0))
                continue

            def rel(p):
                (ri, ti), (rj, tj) = p[i], p[j]
                r = rj @ ri.T
                return r, tj - r @ ti, max(np.linalg.norm(ti), np.linalg.norm(tj))

            rg, tg, sg = rel(gt)
            re_, te, se = rel(est)
            rot = rot_angle_deg(rg, re_)
            if np.linalg.norm(tg) <= 1e-10 * sg:
                tr = 0.0
            elif np.linalg.norm(te) <= 1e-10 * se:
                tr = 180.0
            else:
                tr = dir_angle_deg(tg, te)
            out.append((rot, tr))
    return out


def auc_colmap(errors, t):
    """COLMAP's compute_auc (min_error = 0) for one threshold, in percent."""
    e = np.sort(np.asarray(errors, dtype=float))
    n = len(e)
    if n == 0:
        return 0.0
    recalls = np.r_[0.0, (np.arange(n) + 1) / n]
    e = np.r_[0.0, e]
    last = np.searchsorted(e, t, side="right")
    r = np.r_[recalls[:last], recalls[last - 1]]
    x = np.r_[e[:last], t]
    # np.trapezoid (numpy >= 2) written out, so older numpy (np.trapz only) works too.
    return 100.0 * float(np.sum((x[1:] - x[:-1]) * (r[1:] + r[:-1]) / 2.0)) / t


def auc_exact(errors, t):
    """Integral of the recall step function over [0, t] / t, segment by segment."""
    e = np.sort(np.asarray(errors, dtype=float))
    n = len(e)
    if n == 0:
        return 0.0
    area = 0.0
    # recall is k/n on [e_{k-1}, e_k) (e_{-1} = 0) and 1 after the last error.
    edges = np.concatenate([[0.0], e, [np.inf]])
    for k in range(n + 1):
        lo, hi = max(edges[k], 0.0), min(edges[k + 1], t)
        if hi > lo:
            area += (hi - lo) * k / n
    return 100.0 * area / t


# ---------------------------------------------------------------- vggt


def mat_to_quat(m):
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    tr = np.trace(m)
    cands = [tr, m[0, 0], m[1, 1], m[2, 2]]
    k = int(np.argmax(cands))
    if k == 0:
        s = math.sqrt(1.0 + tr) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif k == 1:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif k == 2:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return q / np.linalg.norm(q)


def se3(r, t):
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def se3_inv(m):
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def vggt_errors(gt, est):
    names = sorted(n for n in gt if n in est)
    out = []
    eps = 1e-15
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            i1, i2 = names[a], names[b]
            rel_gt = se3(*gt[i1]) @ se3_inv(se3(*gt[i2]))
            rel_pr = se3(*est[i1]) @ se3_inv(se3(*est[i2]))
            qg, qp = mat_to_quat(rel_gt[:3, :3]), mat_to_quat(rel_pr[:3, :3])
            loss_q = max(1 - float(np.dot(qp, qg)) ** 2, eps)
            rot = math.degrees(math.acos(1 - 2 * loss_q))
            tg, tp = rel_gt[:3, 3], rel_pr[:3, 3]
            tp = tp / (np.linalg.norm(tp) + eps)
            tg = tg / (np.linalg.norm(tg) + eps)
            loss_t = max(1.0 - float(np.dot(tp, tg)) ** 2, eps)
            err_t = math.acos(math.sqrt(1 - loss_t))
            if not math.isfinite(err_t):
                err_t = 1e6
            tr = err_t * 180.0 / np.pi
            tr = min(tr, abs(180 - tr))
            out.append((rot, tr))
    return out


def calculate_auc_np(r_error, t_error, max_threshold):
    """VGGT's calculate_auc_np, returned in percent."""
    if len(r_error) == 0:
        return 0.0
    max_errors = np.max(np.stack([r_error, t_error], axis=1), axis=1)
    bins = np.arange(max_threshold + 1)
    histogram, _ = np.histogram(max_errors, bins=bins)
    normalized = histogram.astype(float) / float(len(max_errors))
    return 100.0 * float(np.mean(np.cumsum(normalized)))


# ---------------------------------------------------------------- gluemap-ref


def gluemap_ref_errors(gt, est):
    names = sorted(n for n in gt if n in est)
    if len(names) < 2:
        return []

    def rels(p):
        out = {}
        for i in names:
            ri, ti = p[i]
            ci = -ri.T @ ti
            for j in names:
                rj, tj = p[j]
                cj = -rj.T @ tj
                t = rj @ (ci - cj)
                nt = np.linalg.norm(t)
                t = np.zeros(3) if nt < 1e-10 else t / nt
                out[(i, j)] = (rj @ ri.T, t)
        return out

    rg, rp = rels(gt), rels(est)
    rot = {}
    for a, i in enumerate(names):
        for j in names[a:]:
            (ra, _), (rb, _) = rg[(i, j)], rp[(i, j)]
            # (j, i) has the transposed matrices, hence the same error; one value keeps exact ties.
            rot[(i, j)] = rot[(j, i)] = math.degrees(math.acos(np.clip(1 - np.sum((rb - ra) ** 2) / 4, -1, 1)))
    out = []
    for key in rg:
        (_, ta), (_, tb) = rg[key], rp[key]
        tr = math.degrees(math.acos(np.clip(1 - np.sum((tb - ta) ** 2) / 2, -1, 1)))
        out.append((rot[key], tr))
    return out


def auc_trapezoid(errors, t):
    e = np.sort(np.asarray(errors, dtype=float))
    if len(e) == 0:
        return 0.0
    x = np.concatenate([[0.0], e[e <= t], [t]])
    y = np.searchsorted(e, x, side="right") / len(e)
    trapz = getattr(np, "trapezoid", None) or np.trapz
    return 100.0 * float(trapz(y, x)) / t


# ---------------------------------------------------------------- ATE


def umeyama(src, dst):
    """dst ~ s R src + t."""
    mx, my = src.mean(0), dst.mean(0)
    xc, yc = src - mx, dst - my
    sigma = yc.T @ xc / len(src)
    u, d, vt = np.linalg.svd(sigma)
    s = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s[2] = -1
    r = u @ np.diag(s) @ vt
    scale = float(d @ s) / float(np.mean(np.sum(xc**2, axis=1)))
    return scale, r, my - scale * r @ mx


def ate(gt, est):
    names = sorted(n for n in gt if n in est)
    if len(names) < 3:
        return None
    cg = np.array([-gt[n][0].T @ gt[n][1] for n in names])
    ce = np.array([-est[n][0].T @ est[n][1] for n in names])
    s, r, t = umeyama(ce, cg)
    pos = np.linalg.norm(cg - (s * (r @ ce.T).T + t), axis=1)
    rot = np.array([rot_angle_deg(gt[n][0], est[n][0] @ r.T) for n in names])
    return {
        "n_images": len(names),
        "scale": s,
        "position_rmse": float(np.sqrt(np.mean(pos**2))),
        "position_mean": float(np.mean(pos)),
        "position_median": float(np.median(pos)),
        "rotation_rmse_deg": float(np.sqrt(np.mean(rot**2))),
        "rotation_mean_deg": float(np.mean(rot)),
        "rotation_median_deg": float(np.median(rot)),
    }


# ---------------------------------------------------------------- main


def summary(errors, auc_fn, thresholds, gt, est):
    rot = np.array([e[0] for e in errors])
    tr = np.array([e[1] for e in errors])
    mx = np.maximum(rot, tr) if len(errors) else np.array([])
    return {
        "registered": sum(1 for n in gt if n in est),
        "total": len(gt),
        "n_pairs": len(errors),
        "auc": {key: auc_fn(rot, tr, mx, t) for key, t in thresholds},
        "median_rotation_error_deg": float(np.median(rot)) if len(errors) else None,
        "median_translation_error_deg": float(np.median(tr)) if len(errors) else None,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("gt")
    ap.add_argument("est")
    ap.add_argument("--thresholds", default="1,3,5")
    args = ap.parse_args()
    thresholds = [(s, float(s)) for s in args.thresholds.split(",")]
    gt, est = read_poses(args.gt), read_poses(args.est)
    out = {
        "colmap": summary(colmap_errors(gt, est), lambda r, t, m, th: auc_colmap(m, th), thresholds, gt, est),
        "colmap-step": summary(colmap_errors(gt, est), lambda r, t, m, th: auc_exact(m, th), thresholds, gt, est),
        "vggt": summary(vggt_errors(gt, est), lambda r, t, m, th: calculate_auc_np(r, t, int(th)), thresholds, gt, est),
        "gluemap-ref": summary(gluemap_ref_errors(gt, est), lambda r, t, m, th: auc_trapezoid(m, th), thresholds, gt, est),
        "ate": ate(gt, est),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
