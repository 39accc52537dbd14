"""MapAnything as gluemap's local reconstructor: one ``infer`` call per star, centre first.

Follows github.com/facebookresearch/map-anything (``mapanything/models/mapanything/model.py``
``infer``; output keys as ``mapanything/utils/colmap_export.py`` @ 6b0d13f reads them): views
``[{"img": (1, 3, H, W) normalised with the DINOv2 / ImageNet mean and std, "data_norm_type":
["dinov2"]}, …]`` in, one dict per view out with ``camera_poses`` ``(1, 4, 4)``
(camera-to-world), ``intrinsics`` ``(1, 3, 3)`` (network pixels), ``depth_z`` ``(1, H, W, 1)``,
``conf`` ``(1, H, W)`` and ``mask`` ``(1, H, W, 1)``. Called as the official GLUEMAP code calls
it (reference-notes §7.2): ``memory_efficient_inference=False, use_amp=True,
amp_dtype="bf16", apply_mask=True, mask_edges=True, apply_confidence_mask=False,
confidence_percentile=10`` (amp only on CUDA here).

Conversion: ``cam_from_world = inv(camera_poses)``, then
:func:`~gluemap_adapters.feedforward.members_from_cameras`; depth where ``mask`` and
``depth_z > 0``; confidence ``1 − 1/conf``.

Options: ``weights`` (a local folder ``MapAnything.from_pretrained`` reads: config + weights)
or ``hf_repo = "facebook/map-anything"`` (the user's Hugging Face cache only); ``source``;
``device``; ``long_side`` (518).
"""

import numpy as np

from .feedforward import FeedforwardAdapter, members_from_cameras
from .preprocess import LONG_SIDE, imagenet_normalise
from .runtime import BackendUnavailable, load_torch_model, to_numpy

UPSTREAM = "github.com/facebookresearch/map-anything @ 6b0d13f"
INFER_OPTIONS = dict(memory_efficient_inference=False, amp_dtype="bf16", apply_mask=True, mask_edges=True,
                     apply_confidence_mask=False, confidence_percentile=10)


def views_of(batch, to_tensor=lambda a: a):
    """MapAnything's input views of a ``(N, 3, H, W)`` batch in [0, 1]."""
    normalised = imagenet_normalise(batch)
    return [{"img": to_tensor(np.ascontiguousarray(normalised[k][None])), "data_norm_type": ["dinov2"]} for k in range(len(batch))]


def members_from_mapanything_outputs(images, layouts, predictions):
    if len(predictions) != len(images):
        raise ValueError(f"MapAnything returned {len(predictions)} views for a star of {len(images)} images")
    get = lambda key: np.stack([to_numpy(p[key])[0] for p in predictions])  # noqa: E731
    cam_from_world = np.linalg.inv(get("camera_poses").astype(np.float64))
    depth = get("depth_z")[..., 0]
    valid = get("mask")[..., 0] > 0.5
    conf = 1.0 - 1.0 / np.maximum(get("conf").astype(np.float64), 1.0)
    return members_from_cameras(images, layouts, cam_from_world, get("intrinsics"), depth, conf, valid)


class MapAnythingAdapter(FeedforwardAdapter):
    name = "mapanything"

    def __init__(self, weights=None, hf_repo=None, source=None, device="auto", long_side=LONG_SIDE, base_dir=""):
        what = f"{self.name} ({UPSTREAM})"
        hint = "install it (pip install git+https://github.com/facebookresearch/map-anything) or set [local.options] source"
        cls = self._open_upstream(what, "mapanything.models", hint, source, device, base_dir).MapAnything

        def state_dict_only():
            raise BackendUnavailable(f"{what}: weights must be a folder MapAnything.from_pretrained reads (config and weights)")

        self.model = load_torch_model(what, self.torch, cls, state_dict_only, weights, hf_repo, base_dir).to(self.device).eval()
        self.long_side = int(long_side)

    def forward(self, batch):
        views = views_of(batch, lambda a: self.torch.from_numpy(a).to(self.device))
        with self.torch.no_grad():
            return self.model.infer(views, use_amp=self.device.type == "cuda", **INFER_OPTIONS)

    def members(self, images, layouts, outputs):
        return members_from_mapanything_outputs(images, layouts, outputs)


class StandInMapAnythingAdapter(MapAnythingAdapter):
    """``standin-mapanything``: the MapAnything adapter's conversion driven by the STAND-IN
    network of :mod:`gluemap_adapters.standins.mapanything`. For tests; never a default."""

    name = "standin-mapanything"

    def __init__(self, scene, base_dir="", long_side=LONG_SIDE, **standin_options):
        from .standins.mapanything import StandInMapAnything

        self.model = StandInMapAnything(scene, base_dir=base_dir, long_side=long_side, **standin_options)
        self.long_side = int(long_side)

    def forward(self, batch):
        return self.model.infer(views_of(batch), use_amp=False, **INFER_OPTIONS)
