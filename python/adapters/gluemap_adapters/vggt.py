"""VGGT as gluemap's local reconstructor: one forward pass per star, centre first.

Follows github.com/facebookresearch/vggt (``vggt/models/vggt.py``, ``vggt/utils/pose_enc.py``
@ 62c6f8d): ``VGGT()(images)`` takes ``(B, S, 3, H, W)`` RGB in [0, 1] (normalised inside) and
returns ``pose_enc`` ``(B, S, 9)`` = translation (3), quaternion **x, y, z, w** (scalar last),
``fov_h``, ``fov_w``, of ``cam_from_world`` with the first frame as the world; ``depth``
``(B, S, H, W, 1)`` (camera z) and ``depth_conf`` ``(B, S, H, W)`` (``1 + exp(·)`` ≥ 1).
Upstream runs it under bf16 autocast on GPUs of compute capability ≥ 8, else fp16.

Conversion: :func:`decode_pose_encoding` is ``pose_encoding_to_extri_intri`` in numpy
(``fy = (H/2) / tan(fov_h/2)``, ``fx = (W/2) / tan(fov_w/2)`` on the canvas size,
``c = (W/2, H/2)``), then :func:`~gluemap_adapters.feedforward.members_from_cameras`
(``cam_from_star``, focal in original pixels, depth on the image's own window). The confidence
gluemap gets is ``1 − 1/depth_conf`` in [0, 1); depth is kept where it is positive and that
confidence exceeds ``conf_threshold`` (0: all, as the official GLUEMAP code).

Options: ``weights`` (a local ``.pt`` / ``.safetensors`` state dict, or a folder for
``from_pretrained``) or ``hf_repo = "facebook/VGGT-1B"`` (the user's Hugging Face cache only);
``source`` (an upstream checkout); ``device``; ``conf_threshold``; ``long_side`` (518).
"""

import numpy as np

from .colmap_text import quat_to_matrix
from .feedforward import FeedforwardAdapter, members_from_cameras
from .preprocess import LONG_SIDE
from .runtime import autocast_dtype, load_torch_model, run_under_autocast, to_numpy

UPSTREAM = "github.com/facebookresearch/vggt @ 62c6f8d"


def decode_pose_encoding(pose_enc, height, width):
    """``(cam_from_world (S, 4, 4), intrinsics (S, 3, 3))`` of one star's ``(S, 9)`` encoding."""
    pose_enc = np.asarray(pose_enc, dtype=np.float64)
    s = pose_enc.shape[0]
    extrinsics = np.tile(np.eye(4), (s, 1, 1))
    intrinsics = np.zeros((s, 3, 3))
    for k in range(s):
        t, (x, y, z, w) = pose_enc[k, :3], pose_enc[k, 3:7]
        extrinsics[k, :3, :3] = quat_to_matrix(np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z]))
        extrinsics[k, :3, 3] = t
        fov_h, fov_w = pose_enc[k, 7], pose_enc[k, 8]
        intrinsics[k] = [[(width / 2.0) / np.tan(fov_w / 2.0), 0, width / 2.0],
                         [0, (height / 2.0) / np.tan(fov_h / 2.0), height / 2.0], [0, 0, 1]]
    return extrinsics, intrinsics


def members_from_vggt_outputs(images, layouts, outputs, conf_threshold=0.0):
    pose_enc = outputs["pose_enc"][0]
    depth = outputs["depth"][0][..., 0]
    if pose_enc.shape[0] != len(images):
        raise ValueError(f"VGGT returned {pose_enc.shape[0]} frames for a star of {len(images)} images")
    h, w = depth.shape[-2:]
    cam_from_world, intrinsics = decode_pose_encoding(pose_enc, h, w)
    conf = 1.0 - 1.0 / np.maximum(outputs["depth_conf"][0].astype(np.float64), 1.0)
    return members_from_cameras(images, layouts, cam_from_world, intrinsics, depth, conf, conf > conf_threshold)


class VGGTAdapter(FeedforwardAdapter):
    name = "vggt"

    def __init__(self, weights=None, hf_repo=None, source=None, device="auto", conf_threshold=0.0, long_side=LONG_SIDE,
                 base_dir=""):
        what = f"{self.name} ({UPSTREAM})"
        hint = "install it (pip install git+https://github.com/facebookresearch/vggt) or set [local.options] source"
        cls = self._open_upstream(what, "vggt.models.vggt", hint, source, device, base_dir).VGGT
        self.model = load_torch_model(what, self.torch, cls, cls, weights, hf_repo, base_dir).to(self.device).eval()
        self.dtype = autocast_dtype(self.torch, self.device)
        self.conf_threshold = float(conf_threshold)
        self.long_side = int(long_side)

    def forward(self, batch):
        images = self.torch.from_numpy(batch)[None].to(self.device)
        out = run_under_autocast(self.torch, self.dtype, lambda: self.model(images))
        return {k: to_numpy(out[k]) for k in ("pose_enc", "depth", "depth_conf")}

    def members(self, images, layouts, outputs):
        return members_from_vggt_outputs(images, layouts, outputs, self.conf_threshold)


class StandInVGGTAdapter(VGGTAdapter):
    """``standin-vggt``: the VGGT adapter's conversion driven by the STAND-IN network of
    :mod:`gluemap_adapters.standins.vggt`. For tests; never a default, never reported as VGGT."""

    name = "standin-vggt"

    def __init__(self, scene, base_dir="", conf_threshold=0.0, long_side=LONG_SIDE, **standin_options):
        from .standins.vggt import StandInVGGT

        self.model = StandInVGGT(scene, base_dir=base_dir, long_side=long_side, **standin_options)
        self.conf_threshold = float(conf_threshold)
        self.long_side = int(long_side)

    def forward(self, batch):
        return self.model(batch[None])
