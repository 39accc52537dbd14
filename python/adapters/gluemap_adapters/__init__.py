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

# Trackers ([local] tracker = "python"): ``track(images, queries) -> (tracks, visible)``,
# ``images`` the star's image dicts (centre first, as above), ``queries`` a float64 (Q, 2)
# array of the centre's candidate query points in original pixels (COLMAP convention: the
# centre of the top-left pixel is (0.5, 0.5)); ``tracks`` float64 (N, T, 2) in each member's
# original pixels, ``visible`` bool (N, T); row 0 is the centre (the queries, visible).
TRACKERS = {
    "vggsfm": ("gluemap_adapters.vggsfm", "VGGSfMTrackerAdapter"),
    "standin-vggsfm": ("gluemap_adapters.vggsfm", "StandInVGGSfMTrackerAdapter"),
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


def _create(table, what, name, options):
    if name not in table:
        raise ValueError(f"unknown {what} adapter {name!r}; known: {', '.join(sorted(table))}")
    module, cls = table[name]
    return getattr(importlib.import_module(module), cls)(**options)


def create_retriever(name, options):
    """The retriever adapter ``name`` from its options dict (``[retrieval.options]`` minus the
    bridge's own keys, plus ``base_dir`` and ``images_dir``)."""
    return _create(RETRIEVERS, "retriever", name, options)


def create_pair_scorer(name, options):
    """The pair-scorer adapter ``name`` from its options dict (``[pair_scoring.options]`` minus
    the bridge's own keys, plus ``base_dir`` and ``images_dir``)."""
    return _create(PAIR_SCORERS, "pair-scorer", name, options)


def create_tracker(name, options):
    """The tracker adapter ``name`` from its options dict (``[local.tracker_options]`` minus the
    bridge's own keys, plus ``base_dir`` and ``images_dir``)."""
    return _create(TRACKERS, "tracker", name, options)
