"""CUDA out of memory on a star: run it again split in two, both halves around the centre, and
join the halves into one star (issue #13 item 6).

Each half is a star of its own (centre first), reconstructed up to its own unknown scale. The
centre's depth map is in both, so the second half is brought to the first's scale by
``s = median(z_A / z_B)`` over the centre pixels where both depths are positive; its members'
translations and depths are multiplied by ``s``. When a half runs out of memory too, the star
fails with a message naming it (the host records it in ``report.json`` ``failed_stars`` and
goes on with the other stars).
"""

import logging

import numpy as np

from .preprocess import sample_nearest
from .runtime import is_out_of_memory, release_cuda_memory


class StarOutOfMemory(RuntimeError):
    pass


def _star_name(images):
    c = images[0]
    return f"star of image {c['image_id']} ({c['name']}), {len(images)} images"


def join_halves(first, second, centre_id):
    """One member list from two halves' (each with the centre ``centre_id``), in the first's scale."""
    za = next(m for m in first if m["image_id"] == centre_id).get("depth")
    zb = next(m for m in second if m["image_id"] == centre_id).get("depth")
    if za is None or zb is None:
        raise StarOutOfMemory("cannot join the halves of a split star without the centre's depth")
    if zb.shape != za.shape:
        zb = sample_nearest(zb, za.shape[1], za.shape[0])
    both = (za > 0) & (zb > 0) & np.isfinite(za) & np.isfinite(zb)
    if not both.any():
        raise StarOutOfMemory("the halves of a split star share no valid depth of the centre")
    s = float(np.median(za[both] / zb[both]))
    joined = list(first)
    for m in second:
        if m["image_id"] == centre_id:
            continue
        m = dict(m)
        m["translation"] = [s * t for t in m["translation"]]
        if m.get("depth") is not None:
            m["depth"] = np.ascontiguousarray(m["depth"] * np.float32(s), dtype=np.float32)
        joined.append(m)
    return joined


LOG = logging.getLogger("gluemap_adapters")


def reconstruct_splitting_on_oom(infer, images):
    """``infer(images)``; on out of memory, ``infer`` on two halves joined by :func:`join_halves`."""
    try:
        return infer(images)
    except Exception as e:  # noqa: BLE001 - only out-of-memory errors are handled
        if not is_out_of_memory(e):
            raise
        if len(images) < 3:
            raise StarOutOfMemory(f"{_star_name(images)}: out of memory ({e}); too small to split") from e
        first_error = e
    release_cuda_memory()
    centre, rest = images[0], images[1:]
    k = (len(rest) + 1) // 2
    halves = [[centre] + rest[:k], [centre] + rest[k:]]
    LOG.warning("%s: out of memory (%s); retrying as two stars of %d and %d images", _star_name(images), first_error,
                len(halves[0]), len(halves[1]))
    outputs = []
    for half in halves:
        try:
            outputs.append(infer(half))
        except Exception as e:  # noqa: BLE001
            if is_out_of_memory(e):
                raise StarOutOfMemory(
                    f"{_star_name(images)}: out of memory, and again on a half of {len(half)} images after splitting it in two ({e})"
                ) from e
            raise
        release_cuda_memory()
    return join_halves(outputs[0], outputs[1], centre["image_id"])
