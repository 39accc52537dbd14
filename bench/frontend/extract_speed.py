#!/usr/bin/env python3
"""Feature extraction speed against COLMAP on this CPU, every dev scene, repeated (issue #15 item 1).

Per scene and round, in the same run and with the same threads: `pycolmap.extract_features` (CPU,
SIMPLE_RADIAL, one camera per image) and `gluemap features --camera-mode per-image`, each into a
fresh database, wall time of each; the order of the two tools alternates between rounds. On a
shared machine one extraction's wall time moves by ±20 % from minute to minute, so each scene is
measured `--rounds` times and the ratio reported is the median of the per-round ratios (ours /
COLMAP, both measured back to back); every raw time is kept. `--baseline BIN` adds an older gluemap
binary to the same rounds (its ratio is reported beside), to measure a change in one run. The last round's two databases are
compared: keypoint counts per image, ours / COLMAP.

Writes `extract_speed.json` (raw) and `extract_speed.md` into --out.

    .venv/bin/python bench/frontend/extract_speed.py --gluemap target/release/gluemap --rounds 3
"""

import argparse
import json
import sqlite3
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import downstream  # noqa: E402  (bench/frontend/downstream.py)
import run as frontend  # noqa: E402  (bench/frontend/run.py)


def keypoints(db):
    con = sqlite3.connect(str(db))
    n = dict(con.execute("SELECT i.name, k.rows FROM images i JOIN keypoints k ON k.image_id = i.image_id"))
    con.close()
    return n


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="*", default=frontend.SCENES)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--gluemap", type=Path, default=frontend.REPO / "target" / "release" / "gluemap")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gluemap_extract_speed"))
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--baseline", type=Path, help="an older gluemap binary, measured in the same rounds")
    args = ap.parse_args()
    if not args.gluemap.exists():
        sys.exit(f"{args.gluemap} not found: cargo build --release -p gluemap-cli")
    cpu, flags = frontend.cpu_info()
    version = subprocess.run([str(args.gluemap), "--version"], check=True, capture_output=True, text=True).stdout.strip()
    if args.baseline:
        version += " (baseline: " + subprocess.run([str(args.baseline), "--version"], check=True, capture_output=True,
                                                    text=True).stdout.strip() + ")"
    env = dict(threads=args.threads, rounds=args.rounds, cpu=cpu, avx2="avx2" in flags,
               avx512f="avx512f" in flags, gluemap=version, date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    results = {}
    for name in args.scenes:
        scene = frontend.DATA / name
        w = args.work / name
        w.mkdir(parents=True, exist_ok=True)
        runs = []
        for k in range(args.rounds):
            times = {}
            tools = ["colmap", "ours"] + (["baseline"] if args.baseline else [])
            order = tools[k % len(tools):] + tools[:k % len(tools)]
            for tool in order:
                db = w / f"{tool}.db"
                if db.exists():
                    db.unlink()
                binary = args.baseline if tool == "baseline" else args.gluemap
                times[tool] = downstream.extract("colmap" if tool == "colmap" else "ours", binary, scene / "images", db,
                                                 args.threads)
            run = dict(colmap_s=times["colmap"], ours_s=times["ours"], ratio=times["ours"] / times["colmap"],
                       first=order[0])
            if args.baseline:
                run.update(baseline_s=times["baseline"], baseline_ratio=times["baseline"] / times["colmap"])
            runs.append(run)
            frontend.log(f"{name} round {k}: COLMAP {times['colmap']:.2f} s, ours {times['ours']:.2f} s "
                         f"({times['ours'] / times['colmap']:.3f})")
        kc, ko = keypoints(w / "colmap.db"), keypoints(w / "ours.db")
        results[name] = dict(runs=runs, median_ratio=statistics.median(r["ratio"] for r in runs),
                             colmap_median_s=statistics.median(r["colmap_s"] for r in runs),
                             ours_median_s=statistics.median(r["ours_s"] for r in runs),
                             images=len(ko), keypoints_ratio=sum(ko.values()) / max(1, sum(kc.values())))
        if args.baseline:
            results[name].update(baseline_median_ratio=statistics.median(r["baseline_ratio"] for r in runs),
                                 baseline_median_s=statistics.median(r["baseline_s"] for r in runs))
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "extract_speed.json").write_text(json.dumps(dict(env=env, scenes=results), indent=1))
        write_table(results, env, args.out / "extract_speed.md")


def write_table(results, env, path):
    base = any("baseline_median_ratio" in r for r in results.values())
    lines = ["# Feature extraction speed against COLMAP (`bench/frontend/extract_speed.py`)", "",
             f"{env['date']}; {env['cpu']}, {env['threads']} threads, {env['rounds']} rounds per scene; "
             f"`{env['gluemap']}` (SIFT runs its AVX2 code: it has no AVX-512 path). Ratio = gluemap / pycolmap "
             "4.2.1 wall time, the two measured back to back; the median over the rounds.", "",
             "| scene | images | COLMAP s (median) | ours s (median) | ratio (median) | ratio per round | keypoints ours / COLMAP |"
             + (" baseline ratio (median) |" if base else ""),
             "|---|---|---|---|---|---|---|" + ("---|" if base else "")]
    tc = to = 0.0
    for name, r in results.items():
        tc += r["colmap_median_s"]
        to += r["ours_median_s"]
        per = ", ".join(f"{x['ratio']:.3f}" for x in r["runs"])
        lines.append(f"| {name} | {r['images']} | {r['colmap_median_s']:.2f} | {r['ours_median_s']:.2f} | "
                     f"**{r['median_ratio']:.3f}** | {per} | {r['keypoints_ratio']:.3f} |"
                     + (f" {r['baseline_median_ratio']:.3f} |" if base else ""))
    if results:
        tb = sum(r.get("baseline_median_s", 0.0) for r in results.values())
        lines.append(f"| **all** (sum of medians) | | {tc:.2f} | {to:.2f} | **{to / tc:.3f}** | | |"
                     + (f" {tb / tc:.3f} |" if base else ""))
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
