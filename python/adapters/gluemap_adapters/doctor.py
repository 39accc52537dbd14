"""``python -m gluemap_adapters.doctor [--json] [--options JSON]``: for every adapter, whether it
can run in this Python environment now and why not (package missing, weights missing, no
CUDA, versions). ``gluemap doctor`` runs this in the configured environment and prints it with
the Rust side's checks. ``--options`` is ``{adapter: {option: value}}`` (a config's
``[local.options]``), so the weights a config names are the ones checked. Imports nothing
heavy at module level, and loads no weights (only checks that the files exist)."""

import argparse
import importlib
import importlib.util
import json
import os
import platform
import sys

from . import ADAPTERS, PAIR_SCORERS, RETRIEVERS, TRACKERS


def _version(module):
    try:
        m = importlib.import_module(module)
    except Exception as e:  # noqa: BLE001 - any import failure means "not usable"
        return None, f"{type(e).__name__}: {e}"
    return getattr(m, "__version__", "installed"), None


def _torch_facts():
    version, error = _version("torch")
    facts = {"torch": version, "cuda": False, "cuda_devices": []}
    if version is None:
        return facts, error
    import torch

    facts["cuda"] = bool(torch.cuda.is_available())
    if facts["cuda"]:
        facts["cuda_devices"] = [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]
    return facts, None


def _weights(options, base_dir, section):
    table = "[local.tracker_options]" if section == "tracker" else f"[{section}.options]"
    weights, repo = options.get("weights"), options.get("hf_repo")
    if weights:
        path = weights if os.path.isabs(weights) else os.path.join(base_dir, weights)
        return (path, None) if os.path.exists(path) else (path, f"weights {path} do not exist")
    if repo:
        try:
            from huggingface_hub import scan_cache_dir

            cached = {r.repo_id for r in scan_cache_dir().repos}
        except Exception as e:  # noqa: BLE001
            return repo, f"cannot read the Hugging Face cache ({e})"
        return (repo, None) if repo in cached else (repo, f"{repo} is not in the local Hugging Face cache")
    if section not in ("local", "tracker"):  # SALAD and DG++ load a checkpoint file only
        return None, f"no weights configured: set {table} weights (a local checkpoint)"
    return None, f"no weights configured: set {table} weights (a local checkpoint) or hf_repo (already cached)"


# The upstream package each learned adapter imports, and where to get it.
UPSTREAM_MODULES = {
    "pi3": ("pi3.models.pi3", "github.com/yyfz/Pi3 @ 11e5fa3"),
    "vggt": ("vggt.models.vggt", "github.com/facebookresearch/vggt @ 62c6f8d"),
    "mapanything": ("mapanything.models", "github.com/facebookresearch/map-anything @ 6b0d13f"),
    "salad": ("vpr_model", "github.com/serizba/salad (a checkout named by source)"),
    "dgpp": ("mast3r.model", "github.com/thuanaislab/doppelgangers-plusplus @ d012c83 (a checkout named by source)"),
    "vggsfm": ("vggsfm.models", "github.com/facebookresearch/vggsfm @ 7a296a8"),
}


def check(name, options=None, base_dir="", slot="local-reconstructor"):
    """One adapter's usability here: a dict (``adapter``, ``standin``, ``usable``, ``reasons``,
    ``notes``, ``facts``)."""
    options = dict(options or {})
    base_dir = options.pop("base_dir", base_dir)
    reasons, notes, facts = [], [], {}
    for module in ("numpy", "PIL"):
        version, error = _version(module)
        facts[module] = version
        if error:
            reasons.append(f"{module} missing ({error})")
    standin = name.startswith("standin-")
    if standin:
        notes.append("stand-in: outputs come from a synthetic scene's ground truth; never a real model")
        scene = options.get("scene")
        if scene:
            folder = scene if os.path.isabs(scene) else os.path.join(base_dir, scene)
            if not os.path.isdir(os.path.join(folder, "gt")):
                reasons.append(f"scene {folder}: no gt/ model")
    elif name in UPSTREAM_MODULES:
        module, upstream = UPSTREAM_MODULES[name]
        facts["upstream"] = upstream
        torch_facts, error = _torch_facts()
        facts.update(torch_facts)
        if error:
            reasons.append(f"PyTorch missing ({error})")
        else:
            if slot == "tracker" and options.get("module"):  # another home of TrackerPredictor
                module = options["module"]
            source = options.get("source")
            if source:
                folder = source if os.path.isabs(source) else os.path.join(base_dir, source)
                if os.path.isdir(folder) and folder not in sys.path:
                    sys.path.insert(0, folder)
            version, error = _version(module)
            facts[module.split(".")[0]] = version
            if error:
                reasons.append(f"{module} missing ({error}): install {upstream} or set source")
            if slot == "tracker" and options.get("query_source") == "aliked":
                facts["lightglue"], error = _version("lightglue")
                if error:
                    reasons.append(f"query_source = \"aliked\" needs LightGlue ({error})")
            if not facts["cuda"]:
                device = options.get("device", "auto")
                if device.startswith("cuda"):
                    reasons.append(f"device = {device!r} but no CUDA device is visible")
                else:
                    notes.append("no CUDA: runs on the CPU (slow)")
        section = {"retriever": "retrieval", "pair-scorer": "pair_scoring", "tracker": "tracker"}.get(slot, "local")
        where, error = _weights(options, base_dir, section)
        facts["weights"] = where
        if error:
            reasons.append(error)
    return {"adapter": name, "slot": slot, "standin": standin, "usable": not reasons, "reasons": reasons,
            "notes": notes, "facts": facts}


def report(options_by_adapter=None):
    options_by_adapter = options_by_adapter or {}
    return {
        "python": sys.executable,
        "python_version": platform.python_version(),
        "adapters": [check(name, options_by_adapter.get(name)) for name in sorted(ADAPTERS)]
        + [check(name, options_by_adapter.get(name), slot="retriever") for name in sorted(RETRIEVERS)]
        + [check(name, options_by_adapter.get(name), slot="pair-scorer") for name in sorted(PAIR_SCORERS)]
        + [check(name, options_by_adapter.get(name), slot="tracker") for name in sorted(TRACKERS)],
    }


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m gluemap_adapters.doctor")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--options", default="{}", help="JSON {adapter: {option: value}}")
    args = parser.parse_args(argv)
    out = report(json.loads(args.options))
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"python {out['python_version']} ({out['python']})")
    for a in out["adapters"]:
        state = "usable" if a["usable"] else "NOT usable"
        print(f"  {a['adapter']:<20} {a['slot']:<20} {state}")
        for r in a["reasons"]:
            print(f"      - {r}")
        for n in a["notes"]:
            print(f"      · {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
