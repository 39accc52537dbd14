#!/usr/bin/env python3
"""Covisibility from depth (paper §3.2) against ground truth, on synthetic scenes.

For each scene (rendered by bench/hybrid/run.py into WORK/<kind>/scene, database in
WORK/<kind>/base) three local stages are run on the same stars:

  gt         preset exact,    [local] covisibility = depth  (exact depth and poses: the true
             round-trip overlap, the reference for the others)
  depth      preset PRESET,   covisibility = depth          (what the pipeline uses)
  footprint  preset PRESET,   covisibility = backend        (the backend's own footprint model)

and the member overlaps of every star edge (centre, member) are read from
cache/local/stars/*.json. Reported per scene: Pearson and Spearman correlation of `depth` and
`footprint` with `gt`; and, among the edges whose member pose is wrong in the star (relative
rotation > 5° from GT: outlier stars and Doppelganger confusions), how many get overlap < 0.05
(effectively removed from the averaging) under `depth`, against the correct edges.

Usage: .venv/bin/python bench/hybrid/covisibility.py --gluemap target/bench-fast/gluemap \
          [--kinds room,courtyard] [--preset pi3-like] [--seed 0] [--work /tmp/hybrid] [--out bench/hybrid]
Writes OUT/covisibility.json and OUT/covisibility.md.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pycolmap

HERE = Path(__file__).resolve().parent


def quat_to_rot(q_wxyz):
    w, x, y, z = q_wxyz
    return pycolmap.Rotation3d(np.array([x, y, z, w])).matrix()


def read_gt_rotations(gt):
    rec = pycolmap.Reconstruction(str(gt))
    return {im.image_id: im.cam_from_world().rotation.matrix() for im in rec.images.values() if im.has_pose}


def run_local(gluemap, kind_dir, scene, preset, seed, covis, out):
    cfg = kind_dir / f"covis_{out}.toml"
    cfg.write_text(
        f'[run]\ndatabase = "{kind_dir / "base" / "database.db"}"\noutput = "{kind_dir / ("covis_" + out)}"\n'
        f'[local]\nbackend = "synthetic"\ncovisibility = "{covis}"\n[local.options]\nscene = "{scene}"\n'
        f'preset = "{preset}"\nseed = {seed}\n[tracks]\nuse = ["sift"]\n'
    )
    subprocess.run([str(gluemap), "--config", str(cfg), "-q"], check=True)
    edges = {}
    for f in sorted((kind_dir / ("covis_" + out) / "cache" / "local" / "stars").glob("*.json")):
        s = json.loads(f.read_text())
        m = s["members"]
        if not m:
            continue
        c = m[0]
        for x in m[1:]:
            edges[(c["image_id"], x["image_id"])] = (x["overlap"], quat_to_rot(x["q_wxyz"]) @ quat_to_rot(c["q_wxyz"]).T)
    return edges


def rank(a):
    r = np.empty(len(a))
    r[np.argsort(a)] = np.arange(len(a))
    return r


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gluemap", default="target/bench-fast/gluemap")
    ap.add_argument("--kinds", default="room,courtyard")
    ap.add_argument("--preset", default="pi3-like")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", default="/tmp/hybrid")
    ap.add_argument("--out", default=str(HERE))
    a = ap.parse_args()
    gluemap = Path(a.gluemap).resolve()
    results = []
    for kind in a.kinds.split(","):
        kd = Path(a.work) / kind
        scene = kd / "scene"
        gt_rot = read_gt_rotations(scene / "gt")
        gt = run_local(gluemap, kd, scene, "exact", a.seed, "depth", "gt")
        dep = run_local(gluemap, kd, scene, a.preset, a.seed, "depth", "depth")
        fp = run_local(gluemap, kd, scene, a.preset, a.seed, "backend", "footprint")
        keys = sorted(set(gt) & set(dep) & set(fp))
        g = np.array([gt[k][0] for k in keys])
        d = np.array([dep[k][0] for k in keys])
        f = np.array([fp[k][0] for k in keys])
        wrong = []
        for k in keys:
            c, m = k
            r_true = gt_rot[m] @ gt_rot[c].T
            r_star = dep[k][1]
            ang = np.degrees(np.arccos(np.clip((np.trace(r_true.T @ r_star) - 1) / 2, -1, 1)))
            wrong.append(ang > 5.0)
        wrong = np.array(wrong)
        row = {
            "kind": kind,
            "edges": len(keys),
            "pearson_depth": float(np.corrcoef(g, d)[0, 1]),
            "pearson_footprint": float(np.corrcoef(g, f)[0, 1]),
            "spearman_depth": float(np.corrcoef(rank(g), rank(d))[0, 1]),
            "spearman_footprint": float(np.corrcoef(rank(g), rank(f))[0, 1]),
            "wrong_edges": int(wrong.sum()),
            "wrong_removed_depth": int(((d < 0.05) & wrong).sum()),
            "wrong_removed_footprint": int(((f < 0.05) & wrong).sum()),
            "right_removed_depth": int(((d < 0.05) & ~wrong).sum()),
            "right_removed_footprint": int(((f < 0.05) & ~wrong).sum()),
            "mean_overlap_wrong_depth": float(d[wrong].mean()) if wrong.any() else None,
            "mean_overlap_right_depth": float(d[~wrong].mean()),
        }
        print(json.dumps(row), file=sys.stderr)
        results.append(row)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "covisibility.json").write_text(json.dumps({"args": vars(a), "rows": results}, indent=1))
    lines = [
        "# Covisibility from depth vs ground truth",
        "",
        f"`bench/hybrid/covisibility.py --kinds {a.kinds} --preset {a.preset} --seed {a.seed}`",
        "",
        "`gt`: the depth-consistency overlap with exact depth and poses. Correlations over all star edges (centre, member). "
        "Wrong edges: the member's relative rotation in the star is > 5° off GT (outlier stars, Doppelganger confusion); "
        "removed: overlap < 0.05.",
        "",
        "| scene | edges | Pearson depth / footprint | Spearman depth / footprint | wrong edges | wrong removed depth / footprint | right removed depth / footprint | mean overlap wrong / right (depth) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        mw = "–" if r["mean_overlap_wrong_depth"] is None else f"{r['mean_overlap_wrong_depth']:.3f}"
        lines.append(
            f"| {r['kind']} | {r['edges']} | {r['pearson_depth']:.3f} / {r['pearson_footprint']:.3f} | "
            f"{r['spearman_depth']:.3f} / {r['spearman_footprint']:.3f} | {r['wrong_edges']} | "
            f"{r['wrong_removed_depth']} / {r['wrong_removed_footprint']} | {r['right_removed_depth']} / {r['right_removed_footprint']} | "
            f"{mw} / {r['mean_overlap_right_depth']:.3f} |"
        )
    (out / "covisibility.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
