"""gluemap: hybrid global Structure-from-Motion with COLMAP interop, from Python.

Names and shapes follow pycolmap where a pycolmap user would look for them::

    import gluemap
    rec = gluemap.Reconstruction("out/sparse/0")        # COLMAP binary or text model
    for image_id, image in rec.images.items():
        pose = image.cam_from_world()                  # gluemap.Rigid3d or None
        R, t = pose.rotation.matrix(), pose.translation
    pts = rec.point_array()["xyz"]                      # (N, 3) numpy array

    result = gluemap.run("pipeline.toml")               # or a dict, as the TOML file
    print(gluemap.evaluate("gt/", result.models)["auc"])

The native module (`gluemap._gluemap`, Rust) does the work; every long call releases the GIL,
and the library's log records go to the ``gluemap`` logger of :mod:`logging`.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, List, Mapping, Optional, Sequence, Union

from ._gluemap import (  # noqa: F401
    Camera,
    Database,
    GluemapError,
    Image,
    InputError,
    Point3D,
    Reconstruction,
    Rigid3d,
    Rotation3d,
    __version__,
    default_config,
    merge_stars,
    read_components,
    read_model,
    simulate_stars,
    synth,
)
from ._gluemap import evaluate as _evaluate
from ._gluemap import run as _run

__all__ = [
    "Camera",
    "Database",
    "GluemapError",
    "Image",
    "InputError",
    "Point3D",
    "Reconstruction",
    "Rigid3d",
    "Rotation3d",
    "RunResult",
    "default_config",
    "eval",
    "evaluate",
    "merge_stars",
    "read_components",
    "read_model",
    "run",
    "simulate_stars",
    "synth",
]

PathLike = Union[str, "os.PathLike[str]"]


@dataclasses.dataclass
class RunResult:
    """What :func:`run` returns: the output models (``<output>/sparse/0, 1, …``, largest
    first), the run's ``report.json`` as a dict, and the output folder."""

    models: List[Reconstruction]
    report: dict
    output: str

    @property
    def largest(self) -> Optional[Reconstruction]:
        return self.models[0] if self.models else None


def run(
    config: Union[PathLike, Mapping[str, Any]],
    overrides: Sequence[str] = (),
    from_stage: Optional[str] = None,
) -> RunResult:
    """Runs the pipeline, as ``gluemap --config``.

    ``config`` is a TOML path or a dict of the same sections (``{"run": {"images": ...,
    "output": ...}}``; relative paths then resolve against the current directory);
    ``overrides`` are ``"section.key=value"`` strings (``--set``); ``from_stage`` restarts at a
    stage (``--from``). Stages are cached in ``<output>/cache`` as on the command line.
    Progress goes to the ``gluemap`` logger. Raises :class:`InputError` for a bad config or
    input, :class:`GluemapError` when a stage fails.
    """
    if not isinstance(config, Mapping):
        config = os.fspath(config)
    models, report, output = _run(config, list(overrides), from_stage)
    return RunResult(models=list(models), report=report, output=os.fspath(output))


def evaluate(
    gt: Union[PathLike, Reconstruction],
    model: Union[PathLike, Reconstruction, Sequence[Reconstruction]],
    protocol: str = "colmap",
    thresholds: Sequence[float] = (1.0, 3.0, 5.0),
) -> dict:
    """Relative-pose AUC of ``model`` against ``gt`` (images matched by name), as
    ``gluemap eval --json``: COLMAP's benchmark protocol by default (all pairs, an
    unregistered image counts 180°). ``model`` may be several components (a list, or a folder
    ``0, 1, …`` such as ``<output>/sparse``), scored together."""
    if not isinstance(gt, Reconstruction):
        gt = os.fspath(gt)
    if not isinstance(model, (Reconstruction, list, tuple)):
        model = os.fspath(model)
    elif isinstance(model, tuple):
        model = list(model)
    return _evaluate(gt, model, protocol, [float(t) for t in thresholds])


# ``gluemap.eval(gt, model, protocol=...)``, the name the CLI uses.
eval = evaluate  # noqa: A001
