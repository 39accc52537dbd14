"""π³ (and π³-X) as gluemap's local reconstructor: one forward pass per star, centre first.

Follows the upstream repository github.com/yyfz/Pi3 at commit 11e5fa3 (``pi3/models/pi3.py``):
``Pi3()(imgs)`` takes ``(B, N, 3, H, W)`` RGB in [0, 1] (it normalises with the ImageNet mean
and std itself; ``H``, ``W`` multiples of 14) and returns ``local_points`` ``(B, N, H, W, 3)``
(camera-frame points, ``z = exp(·) > 0``), ``conf`` ``(B, N, H, W, 1)`` (logits),
``camera_poses`` ``(B, N, 4, 4)`` (camera-to-world, OpenCV axes) and ``points`` (world).
Upstream runs it under bf16 autocast on GPUs of compute capability ≥ 8, else fp16.

What gluemap needs and π³ leaves implicit (reference-notes §7.2, §8):

* ``cam_from_star`` of member ``i``: ``inv(P_i) · P_0`` with ``P`` the camera-to-world poses,
  the centre ``P_0`` (re-orthonormalised: the network's rotations are not exactly orthogonal);
* the focal length: recovered with the depth shift from the point map
  (:mod:`gluemap_adapters.focal`), in original pixels; principal point at the image centre;
* depth ``z + shift`` and confidence ``sigmoid(conf)`` on the image's own ``H' × W'`` window
  of the canvas (padding removed), which covers the original image exactly; depth is 0 where
  the confidence is below ``conf_threshold`` (0.1, as upstream's mask).

Options (``[local.options]``): ``weights`` (a local ``.safetensors`` / ``.pth`` file), or
``hf_repo = "yyfz233/Pi3"`` to use the user's own Hugging Face cache (``local_files_only``,
nothing is downloaded); ``source`` (an upstream checkout to import from, else the installed
``pi3`` package); ``variant`` (``"pi3"`` or ``"pi3x"``); ``device`` (``"auto"``, ``"cuda"``,
``"cpu"``); ``conf_threshold``; ``long_side`` (518).
"""

import numpy as np

from .feedforward import FeedforwardAdapter, member, rigid
from .focal import recover_focal_shift
from .preprocess import LONG_SIDE
from .runtime import BackendUnavailable, autocast_dtype, load_torch_model, run_under_autocast, to_numpy

UPSTREAM = "github.com/yyfz/Pi3 @ 11e5fa3"


def members_from_pi3_outputs(images, layouts, outputs, conf_threshold=0.1):
    """gluemap members from π³'s outputs for one star (``B = 1``), numpy arrays."""
    local_points = outputs["local_points"][0]
    conf = outputs["conf"][0][..., 0]
    poses = outputs["camera_poses"][0].astype(np.float64)
    if local_points.shape[0] != len(images) or poses.shape[0] != len(images):
        raise ValueError(f"π³ returned {local_points.shape[0]} frames for a star of {len(images)} images")
    p0 = rigid(poses[0][:3, :3], poses[0][:3, 3])
    members = []
    for k, (im, lay) in enumerate(zip(images, layouts)):
        points = lay.content_hwc(local_points[k])
        confidence = 1.0 / (1.0 + np.exp(-lay.content(conf[k]).astype(np.float64)))
        mask = confidence > conf_threshold
        fit = recover_focal_shift(points, mask, lay)
        if fit is None:
            prior = im.get("prior_focal_length")
            focal, shift = (prior if prior else 1.2 * max(lay.width, lay.height)), 0.0
        else:
            focal, shift = fit
        z = points[..., 2].astype(np.float64) + shift
        z = np.where(mask & np.isfinite(z) & (z > 0), z, 0.0)
        cam_from_star = np.linalg.inv(rigid(poses[k][:3, :3], poses[k][:3, 3])) @ p0
        members.append(member(im["image_id"], cam_from_star, focal, z, confidence))
    return members


class Pi3Adapter(FeedforwardAdapter):
    """The real π³: upstream code and weights the user installed; CUDA when present."""

    name = "pi3"

    def __init__(self, weights=None, hf_repo=None, source=None, variant="pi3", device="auto", conf_threshold=0.1,
                 long_side=LONG_SIDE, base_dir=""):
        what = f"{self.name} ({UPSTREAM})"
        hint = "install it (pip install git+https://github.com/yyfz/Pi3) or set [local.options] source to a checkout"
        if variant == "pi3":
            cls = self._open_upstream(what, "pi3.models.pi3", hint, source, device, base_dir).Pi3
            make, strict = cls, True
        elif variant == "pi3x":
            cls = self._open_upstream(what, "pi3.models.pi3x", hint, source, device, base_dir).Pi3X
            make, strict = (lambda: cls(use_multimodal=False)), False
        else:
            raise BackendUnavailable(f"{what}: variant = {variant!r}: use \"pi3\" or \"pi3x\"")
        model = load_torch_model(what, self.torch, cls, make, weights, hf_repo, base_dir, strict)
        self.model = model.to(self.device).eval()
        self.dtype = autocast_dtype(self.torch, self.device)
        self.conf_threshold = float(conf_threshold)
        self.long_side = int(long_side)

    def forward(self, batch):
        """π³ on one star's ``(N, 3, H, W)`` canvas batch; outputs as numpy."""
        imgs = self.torch.from_numpy(batch)[None].to(self.device)
        out = run_under_autocast(self.torch, self.dtype, lambda: self.model(imgs))
        return {k: to_numpy(out[k]) for k in ("local_points", "conf", "camera_poses")}

    def members(self, images, layouts, outputs):
        return members_from_pi3_outputs(images, layouts, outputs, self.conf_threshold)


class StandInPi3Adapter(Pi3Adapter):
    """``standin-pi3``: the π³ adapter's whole conversion path driven by the STAND-IN network of
    :mod:`gluemap_adapters.standins.pi3` (outputs from a ``gluemap synth`` scene's ground
    truth). For tests of the bridge; never a default, never reported as π³."""

    name = "standin-pi3"

    def __init__(self, scene, base_dir="", conf_threshold=0.1, long_side=LONG_SIDE, **standin_options):
        from .standins.pi3 import StandInPi3

        self.model = StandInPi3(scene, base_dir=base_dir, long_side=long_side, **standin_options)
        self.conf_threshold = float(conf_threshold)
        self.long_side = int(long_side)

    def forward(self, batch):
        return self.model(batch[None])
