#!/usr/bin/env python3
"""The hybrid half of the method on synthetic scenes: each stage's contribution, by config alone.

For every scene kind, `gluemap synth` renders the scene (N images, 640x480, seed 0). One run per
scene extracts and matches (the `base` run); every other run imports its database (`[run]
database`), so all rows of a scene share the same SIFT features and verified pairs, and differ
only in what is asked of them:

  variant      what changes (`--set`)
  stars        the motion-averaging model of the same run as `sift` (sparse/coarse: stars merged
               by rotation + similarity averaging, no bundle adjustment)
  sift         tracks.use=["sift"]                (global refinement with SIFT tracks only)
  sift+deep    tracks.use=["sift","deep"]         (+ deep tracks of the `synthetic` tracker,
               snapped to SIFT keypoints and merged with the SIFT tracks)
  sift+virtual tracks.use=["sift","virtual"]      (+ virtual tracks from the stars' depth)
  full         tracks.use=["sift","deep","virtual"] (the whole method)
  no-covis     as full with local.covisibility=backend (the backend's overlap weights instead
               of the depth-consistency test)

Every run has `[local] tracker = "synthetic"`, so the local stage (stars, deep tracks) is the
same for all variants of a seed and is computed once.

The backend is `synthetic` (plugins/synthetic) at a preset (default pi3-like) reading the scene's
ground truth; its noise draw is `local.options.seed` (the "seed" of the tables). Every model is
scored with `gluemap eval --json` (colmap protocol: all GT pairs, unregistered = 180°).

Usage: .venv/bin/python bench/hybrid/run.py --gluemap target/bench-fast/gluemap \
          [--kinds room,apartment,...] [--images 40] [--seeds 0,1] [--presets pi3-like] \
          [--variants stars,sift,sift+virtual,no-covis] [--set KEY=VALUE ...] [--work /tmp/hybrid] \
          [--out bench/hybrid]
`--set` adds a config key to every variant run (not the `base` run), e.g.
`--set bundle_adjustment.virtual_weight=0.1`; the table's command line names it.
Writes OUT/results.json (every run) and OUT/results.md (mean over seeds per scene/preset/variant).
"""

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
VARIANTS = {
    "sift": ['tracks.use=["sift"]'],
    "sift+deep": ['tracks.use=["sift","deep"]'],
    "sift+virtual": ['tracks.use=["sift","virtual"]'],
    "full": ['tracks.use=["sift","deep","virtual"]'],
    "no-covis": ['tracks.use=["sift","deep","virtual"]', "local.covisibility=backend"],
}


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def run(cmd, **kw):
    log("$", " ".join(str(c) for c in cmd))
    return subprocess.run([str(c) for c in cmd], check=True, **kw)


def evaluate(gluemap, gt, model):
    if not Path(model).exists():
        return None
    out = subprocess.run(
        [str(gluemap), "eval", "--gt", str(gt), "--model", str(model), "--json", "-q"],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gluemap", default="target/bench-fast/gluemap")
    ap.add_argument("--kinds", default="room,apartment,courtyard,street,turntable")
    ap.add_argument("--images", type=int, default=40)
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--presets", default="pi3-like")
    ap.add_argument("--variants", default="stars,sift,sift+deep,sift+virtual,full,no-covis")
    ap.add_argument("--set", action="append", default=[], dest="sets", metavar="KEY=VALUE")
    ap.add_argument("--work", default="/tmp/hybrid")
    ap.add_argument("--out", default=str(HERE))
    a = ap.parse_args()
    gluemap = Path(a.gluemap).resolve()
    work = Path(a.work)
    out_dir = Path(a.out)
    seeds = [int(s) for s in a.seeds.split(",")]
    variants = a.variants.split(",")
    rows = []
    for kind in a.kinds.split(","):
        scene = work / kind / "scene"
        if not (scene / "gt").is_dir():
            run([gluemap, "synth", "--scene", kind, "--images", a.images, "--out", scene, "-q"])
        base = work / kind / "base"
        base_cfg = work / kind / "base.toml"
        base_cfg.write_text(
            f'[run]\nimages = "{scene / "images"}"\noutput = "{base}"\nground_truth = "{scene / "gt"}"\n'
            f'[local]\nbackend = "synthetic"\n[local.options]\nscene = "{scene}"\npreset = "pi3-like"\n'
        )
        t = time.time()
        run([gluemap, "--config", base_cfg, "-q"])
        log(f"{kind}: base run {time.time() - t:.1f} s")
        for preset in a.presets.split(","):
            for seed in seeds:
                out = work / kind / f"{preset}_s{seed}"
                cfg = work / kind / f"{preset}_s{seed}.toml"
                cfg.write_text(
                    f'[run]\ndatabase = "{base / "database.db"}"\noutput = "{out}"\nground_truth = "{scene / "gt"}"\n'
                    f'[local]\nbackend = "synthetic"\ntracker = "synthetic"\n[local.options]\nscene = "{scene}"\n'
                    f'preset = "{preset}"\nseed = {seed}\n[local.tracker_options]\nseed = {seed}\n'
                )
                for variant in variants:
                    if variant == "stars":
                        continue  # scored from the `sift` run's coarse model below
                    sets = [x for s in VARIANTS.get(variant, []) + a.sets for x in ("--set", s)]
                    t = time.time()
                    try:
                        run([gluemap, "--config", cfg, *sets, "-q"])
                    except subprocess.CalledProcessError as e:
                        rows.append({"kind": kind, "preset": preset, "seed": seed, "variant": variant, "error": str(e), "eval": None})
                        log(kind, preset, seed, variant, "FAILED", e)
                        continue
                    seconds = time.time() - t
                    report = json.loads((out / "report.json").read_text())
                    ev = evaluate(gluemap, scene / "gt", out / "sparse")
                    rows.append(
                        {
                            "kind": kind,
                            "preset": preset,
                            "seed": seed,
                            "variant": variant,
                            "seconds": seconds,
                            "eval": ev,
                            "virtual": [(r or {}).get("virtual_tracks") for r in report.get("refinement") or []],
                            "local": report.get("local"),
                            "deep": report.get("deep_tracks"),
                            "components": [c["registered"] for c in report.get("components", [])],
                        }
                    )
                    log(kind, preset, seed, variant, json.dumps(rows[-1]["eval"])[:200])
                    if variant == "sift" and "stars" in variants:
                        rows.append(
                            {
                                "kind": kind,
                                "preset": preset,
                                "seed": seed,
                                "variant": "stars",
                                "seconds": None,
                                "eval": evaluate(gluemap, scene / "gt", out / "sparse" / "coarse"),
                            }
                        )
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps({"args": vars(a), "rows": rows}, indent=1))
    write_table(rows, variants, out_dir / "results.md", a)


def aucs(ev):
    if not ev:
        return [0.0, 0.0, 0.0]
    a = ev["auc"]
    return [a[k] for k in ("1", "3", "5")] if isinstance(a, dict) else list(a)


def write_table(rows, variants, path, a):
    lines = [
        "# Hybrid stages on synthetic scenes",
        "",
        f"`bench/hybrid/run.py --kinds {a.kinds} --images {a.images} --seeds {a.seeds} --presets {a.presets} --variants {a.variants}"
        + "".join(f" --set {x}" for x in a.sets)
        + "`",
        "",
        "AUC@1 / AUC@3 / AUC@5 (colmap protocol), mean over the backend seeds (per-run registered images and model sizes: results.json).",
        "",
        "| scene | preset | " + " | ".join(variants) + " |",
        "|---|---|" + "---|" * len(variants),
    ]
    keys = sorted({(r["kind"], r["preset"]) for r in rows}, key=lambda k: (a.kinds.split(",").index(k[0]), k[1]))
    for kind, preset in keys:
        cells = []
        for v in variants:
            sel = [r for r in rows if r["kind"] == kind and r["preset"] == preset and r["variant"] == v]
            if not sel:
                cells.append("–")
                continue
            m = [statistics.mean(aucs(r["eval"])[i] for r in sel) for i in range(3)]
            cells.append(" / ".join(f"{x:.1f}" for x in m))
        lines.append(f"| {kind} | {preset} | " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
