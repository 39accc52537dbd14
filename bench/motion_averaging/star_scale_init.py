#!/usr/bin/env python3
"""`[motion_averaging] star_scale_init` = `unit` (default) against `tree` (the paper's maximum
spanning tree of measured scale ratios) on the dev scenes: what the start of similarity averaging
changes in gluemap's whole-pipeline result.

For every scene, every database `<work>/<scene>/<db name>` given (default `colmap.db` and
`ours.db`: COLMAP's and gluemap's features and verification, as bench/frontend's `run.py` /
`speed.py` leave them) is run through `gluemap --config` once per setting, everything else
default, and scored with the scene's ground truth (`[run] ground_truth`: COLMAP's benchmark
protocol). Writes `star_scale_init.json` (raw) and `star_scale_init.md` into --out. The
10,000-image street, where the two differ most, is `bench/synthetic/run.sh`.

    .venv/bin/python bench/motion_averaging/star_scale_init.py --gluemap target/release/gluemap \\
        --work /tmp/gluemap_speed_bench
"""

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "frontend"))
import downstream  # noqa: E402  (bench/frontend/downstream.py)
import run as frontend  # noqa: E402  (bench/frontend/run.py)

SETTINGS = ("unit", "tree")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    downstream.add_database_args(ap, ["colmap.db", "ours.db"])
    ap.add_argument("--out", type=Path, default=HERE)
    args = ap.parse_args()
    results = dict(env=downstream.run_env(args.gluemap, args.work), scenes={})
    version = results["env"]["gluemap"]
    lines = ["# `[motion_averaging] star_scale_init`: unit vs tree (bench/motion_averaging/star_scale_init.py)", "",
             f"{results['env']['date']}; `{version}`; databases from `{args.work}`; pipeline defaults otherwise. "
             "AUC@1 / 3 / 5 (COLMAP protocol), registered / total images.", "",
             "| scene | database | unit: AUC@1/3/5 | reg. | tree: AUC@1/3/5 | reg. |",
             "|---|---|---|---|---|---|"]
    totals = {s: [] for s in SETTINGS}
    for name, scene, db_name, db in downstream.matched_databases(args):
        r = {}
        for setting in SETTINGS:
            out = Path("/tmp/gluemap_star_scale_init") / name / db_name / setting
            r[setting] = downstream.gluemap_pipeline(args.gluemap, scene, db, out, args.threads,
                                                     f'\n[motion_averaging]\nstar_scale_init = "{setting}"\n')
            frontend.log(f"{name} {db_name} {setting}: {r[setting].get('auc', r[setting])}")
            if "auc" in r[setting]:
                totals[setting].append(r[setting]["auc"])
        results["scenes"].setdefault(name, {})[db_name] = r

        u, t = downstream.auc_cell(r["unit"]), downstream.auc_cell(r["tree"])
        lines.append(f"| {name} | {db_name} | {u[0]} | {u[1]} | {t[0]} | {t[1]} |")
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "star_scale_init.json").write_text(json.dumps(results, indent=1))
        mean = {s: {k: sum(a[k] for a in v) / len(v) for k in ("1", "3", "5")} if v else None
                for s, v in totals.items()}
        tail = []
        if all(mean.values()):
            tail = [f"| **mean** ({len(totals['unit'])} runs) | | "
                    f"{mean['unit']['1']:.1f} / {mean['unit']['3']:.1f} / {mean['unit']['5']:.1f} | | "
                    f"{mean['tree']['1']:.1f} / {mean['tree']['3']:.1f} / {mean['tree']['5']:.1f} | |"]
        (args.out / "star_scale_init.md").write_text("\n".join(lines + tail) + "\n")


if __name__ == "__main__":
    main()
