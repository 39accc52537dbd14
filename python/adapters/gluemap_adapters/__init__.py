"""Adapters between gluemap's local-reconstructor slot and feedforward backends, run inside
the Python bridge plugin (plugins/python-bridge).

An adapter is an object with ``reconstruct_star(images) -> members``:

* ``images``: one dict per image of the star, the centre first: ``image_id``, ``camera_id``,
  ``name``, ``path`` (the image file), ``width``, ``height``, ``prior_focal_length`` (pixels,
  or None);
* ``members``: one dict per reconstructed image: ``image_id``, ``rotation_wxyz`` and
  ``translation`` of ``cam_from_star`` (the member's pose in the centre camera's frame, one
  unknown scale per star), ``focal_length`` (pixels of the original image), ``overlap`` with
  the centre in [0, 1], optionally ``triangulation_angle_deg``, and ``depth`` / ``confidence``
  (H × W float32 arrays; C-contiguous ones cross into gluemap without a copy).

``ADAPTERS`` names what exists. Stand-ins are named ``standin-…``: they produce their outputs
from ground truth and are never a default or reported as a real model.
"""

import importlib

# Retrievers (the bridge's retriever plugin, ``[retrieval] retriever = "python"``): an object
# with ``candidate_pairs(images) -> [(id1, id2), …]``, ``images`` one dict per image
# (``image_id``, ``name``, ``path``).
RETRIEVERS = {
    "salad": ("gluemap_adapters.salad", "SaladAdapter"),
    "standin-salad": ("gluemap_adapters.salad", "StandInSaladAdapter"),
}

# Pair scorers (``[pair_scoring] scorer = "python"``): ``score(pairs) -> [float, …]`` in [0, 1],
# ``pairs`` one dict per verified pair (``image_id1``, ``image_id2``, ``name1``, ``name2``,
# ``path1``, ``path2``, ``num_matches``, ``num_inliers``, ``has_pose``, ``rotation_wxyz``,
# ``translation``).
PAIR_SCORERS = {
    "dgpp": ("gluemap_adapters.dgpp", "DoppelgangersPlusPlusAdapter"),
    "standin-dgpp": ("gluemap_adapters.dgpp", "StandInDoppelgangersAdapter"),
}

# name -> (module, class)
ADAPTERS = {
    "pi3": ("gluemap_adapters.pi3", "Pi3Adapter"),
    "vggt": ("gluemap_adapters.vggt", "VGGTAdapter"),
    "mapanything": ("gluemap_adapters.mapanything", "MapAnythingAdapter"),
    "standin-gt": ("gluemap_adapters.standin", "GroundTruthStandIn"),
    "standin-pi3": ("gluemap_adapters.pi3", "StandInPi3Adapter"),
    "standin-vggt": ("gluemap_adapters.vggt", "StandInVGGTAdapter"),
    "standin-mapanything": ("gluemap_adapters.mapanything", "StandInMapAnythingAdapter"),
}


def create_local_reconstructor(name, options):
    """The adapter ``name`` built from its options dict (``[local.options]`` minus the bridge's
    own keys, plus ``base_dir``, the config file's folder). With an ``executor`` entry of kind
    ``"ray"`` (gluemap adds it for ``[local] executor = "ray"``) the stars run on a Ray
    cluster (:mod:`gluemap_adapters.ray_executor`)."""
    if name not in ADAPTERS:
        raise ValueError(f"unknown adapter {name!r}; known adapters: {', '.join(sorted(ADAPTERS))}")
    options = dict(options)
    executor = options.pop("executor", None)
    if executor and executor.get("kind") == "ray":
        from .ray_executor import RayExecutor

        return RayExecutor(name, options, executor)
    module, cls = ADAPTERS[name]
    return getattr(importlib.import_module(module), cls)(**options)


def create_retriever(name, options):
    """The retriever adapter ``name`` from its options dict (``[retrieval.options]`` minus the
    bridge's own keys, plus ``base_dir`` and ``images_dir``)."""
    if name not in RETRIEVERS:
        raise ValueError(f"unknown retriever adapter {name!r}; known: {', '.join(sorted(RETRIEVERS))}")
    module, cls = RETRIEVERS[name]
    return getattr(importlib.import_module(module), cls)(**options)


def create_pair_scorer(name, options):
    """The pair-scorer adapter ``name`` from its options dict (``[pair_scoring.options]`` minus
    the bridge's own keys, plus ``base_dir`` and ``images_dir``)."""
    if name not in PAIR_SCORERS:
        raise ValueError(f"unknown pair-scorer adapter {name!r}; known: {', '.join(sorted(PAIR_SCORERS))}")
    module, cls = PAIR_SCORERS[name]
    return getattr(importlib.import_module(module), cls)(**options)
