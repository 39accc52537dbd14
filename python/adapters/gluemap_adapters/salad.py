"""SALAD as gluemap's retriever: a global descriptor per image, candidate pairs by kNN.

Follows the official GLUEMAP code (reference-notes §3.1–§3.2) and SALAD's upstream
(github.com/serizba/salad @ the commit of the user's checkout; ``vpr_model.VPRModel``):
``VPRModel(backbone_arch="dinov2_vitb14", backbone_config={"num_trainable_blocks": 4,
"return_token": True, "norm_layer": True}, agg_arch="SALAD", agg_config={"num_channels": 768,
"num_clusters": 64, "cluster_dim": 128, "token_dim": 256})``, checkpoint loaded with
``strict=False``; ``model(images)`` maps ``(B, 3, H, W)`` to ``(B, 8448)`` L2-normalised
descriptors. Input: the patch-aligned resize with ``S = 322``, ``p = 14`` on a square white
canvas (:mod:`~gluemap_adapters.preprocess`), **normalised with the ImageNet mean and std** as
SALAD's own evaluation does (the official GLUEMAP code feeds [0, 1] images: reference-notes
§3.1 [bug?]). Batches of ``batch_size`` (30) images.

Pairs (§3.2): with more than ``num_neighbors`` (100) images, every image's
``min(num_neighbors, N − 1)`` nearest descriptors (L2, itself excluded); else every pair.
The union, symmetrised (an edge exists if either end retrieved the other), ``id1 < id2``.
SALAD's DINOv2 backbone comes from ``torch.hub`` (``facebookresearch/dinov2``): it must be in
the user's torch hub cache; nothing is downloaded by gluemap.
"""

import numpy as np

from .preprocess import canvas_batch, imagenet_normalise, load_rgb, star_layouts
from .runtime import (
    BackendUnavailable,
    add_source,
    choose_device,
    import_torch,
    import_upstream,
    load_state_dict_file,
    resolve_weights,
    to_numpy,
)

UPSTREAM = "github.com/serizba/salad"
LONG_SIDE = 322
PATCH = 14


def knn_pairs(ids, descriptors, num_neighbors):
    """Candidate pairs ``(id1, id2)``, ``id1 < id2``: every pair up to ``num_neighbors`` images,
    else the symmetrised union of each image's ``num_neighbors`` nearest descriptors."""
    n = len(ids)
    if n <= num_neighbors:
        return [(ids[i], ids[j]) if ids[i] < ids[j] else (ids[j], ids[i]) for i in range(n) for j in range(i + 1, n)]
    d = np.asarray(descriptors, dtype=np.float64)
    sq = np.sum(d * d, axis=1)
    k = min(num_neighbors, n - 1)
    pairs = set()
    for start in range(0, n, 1024):  # distance rows in blocks: memory O(1024 · N)
        block = sq[start:start + 1024, None] + sq[None, :] - 2.0 * d[start:start + 1024] @ d.T
        for r, row in enumerate(block):
            i = start + r
            row[i] = np.inf
            for j in np.argpartition(row, k - 1)[:k]:
                a, b = ids[i], ids[int(j)]
                pairs.add((a, b) if a < b else (b, a))
    return sorted(pairs)


class RetrieverAdapter:
    """Base of the global-descriptor retrievers: subclasses give :meth:`describe`."""

    num_neighbors = 100
    batch_size = 30

    def describe(self, batch):
        raise NotImplementedError

    def descriptors(self, images):
        out = []
        for start in range(0, len(images), self.batch_size):
            chunk = images[start:start + self.batch_size]
            pixels = [load_rgb(im["path"]) for im in chunk]
            # One square canvas for every image (§2.2: SALAD always forces the square).
            layouts, canvas = star_layouts([p.size for p in pixels] + [(1, 1)], LONG_SIDE, PATCH)
            out.append(np.asarray(self.describe(canvas_batch(pixels, layouts[:-1], canvas)), dtype=np.float32))
        return np.concatenate(out) if out else np.zeros((0, 0), np.float32)

    def candidate_pairs(self, images):
        ids = [im["image_id"] for im in images]
        if len(ids) <= self.num_neighbors:
            return knn_pairs(ids, None, self.num_neighbors)
        return knn_pairs(ids, self.descriptors(images), self.num_neighbors)


class SaladAdapter(RetrieverAdapter):
    name = "salad"

    def __init__(self, weights=None, source=None, device="auto", num_neighbors=100, batch_size=30, base_dir="", images_dir=""):
        what = f"{self.name} ({UPSTREAM})"
        if not images_dir:  # at validation, before any work: a database import has no pixels
            raise BackendUnavailable(f"{what} reads the images' pixels: set [run] images")
        self.torch = import_torch(what)
        add_source(source, base_dir)
        vpr = import_upstream("vpr_model", what, "set [retrieval.options] source to a checkout of github.com/serizba/salad")
        path = resolve_weights(weights, base_dir, what)
        self.device = choose_device(self.torch, device, what)
        try:
            model = vpr.VPRModel(
                backbone_arch="dinov2_vitb14",
                backbone_config={"num_trainable_blocks": 4, "return_token": True, "norm_layer": True},
                agg_arch="SALAD",
                agg_config={"num_channels": 768, "num_clusters": 64, "cluster_dim": 128, "token_dim": 256},
            )
        except Exception as e:  # noqa: BLE001 - torch.hub without a cached DINOv2
            raise BackendUnavailable(f"{what}: cannot build VPRModel ({e}); is DINOv2 in the torch hub cache?") from e
        model.load_state_dict(load_state_dict_file(self.torch, path), strict=False)
        self.model = model.to(self.device).eval()
        self.num_neighbors = int(num_neighbors)
        self.batch_size = int(batch_size)

    def describe(self, batch):
        x = self.torch.from_numpy(imagenet_normalise(batch)).to(self.device)
        with self.torch.no_grad():
            return to_numpy(self.model(x))


class StandInSaladAdapter(RetrieverAdapter):
    """``standin-salad``: the SALAD adapter's preprocessing, batching and kNN driven by the
    STAND-IN network of :mod:`gluemap_adapters.standins.salad`. For tests; never a default."""

    name = "standin-salad"

    def __init__(self, scene, base_dir="", images_dir="", num_neighbors=100, batch_size=30, **standin_options):
        from .standins.salad import StandInSalad

        self.model = StandInSalad(scene, base_dir=base_dir, **standin_options)
        self.num_neighbors = int(num_neighbors)
        self.batch_size = int(batch_size)

    def describe(self, batch):
        return self.model(imagenet_normalise(batch))
