"""What the learned adapters share at run time: the upstream code on ``sys.path``, the torch
device and precision, weights from a local path, arrays back to numpy, and CUDA
out-of-memory detection. Nothing here downloads anything."""

import importlib
import os
import sys


class BackendUnavailable(RuntimeError):
    """A backend cannot run here (package, weights or CUDA missing). Raised when the adapter is
    created, so gluemap stops at validation with exit 2, before any work."""


def add_source(source, base_dir=""):
    """Put an upstream source checkout (``source = "…/Pi3"`` in the config) first on ``sys.path``."""
    if not source:
        return None
    folder = source if os.path.isabs(source) else os.path.join(base_dir, source)
    if not os.path.isdir(folder):
        raise BackendUnavailable(f"source = {source!r}: {folder} is not a folder")
    if folder not in sys.path:
        sys.path.insert(0, folder)
    return folder


def import_upstream(module, what, hint):
    """``importlib.import_module(module)`` or a :class:`BackendUnavailable` saying how to get it."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise BackendUnavailable(f"{what}: cannot import {module} ({e}); {hint}") from e


def import_torch(what):
    return import_upstream("torch", what, "install PyTorch in the environment of [local.options] python_executable")


def resolve_weights(weights, base_dir, what):
    """An absolute path to an existing weights file or folder, or a :class:`BackendUnavailable`."""
    if not weights:
        raise BackendUnavailable(f"{what}: set weights = <a local checkpoint> in the adapter's options (nothing is downloaded)")
    path = weights if os.path.isabs(weights) else os.path.join(base_dir, weights)
    if not os.path.exists(path):
        raise BackendUnavailable(f"{what}: weights {path} do not exist")
    return path


def load_state_dict_file(torch, path):
    """A checkpoint's state dict: ``.safetensors`` through safetensors, else ``torch.load``."""
    if path.endswith(".safetensors"):
        from safetensors.torch import load_file

        return load_file(path)
    state = torch.load(path, map_location="cpu", weights_only=True)
    return state.get("model", state) if isinstance(state, dict) else state


def choose_device(torch, device, what):
    """``"auto"`` → CUDA when present, else CPU; ``"cuda"`` without CUDA is an error."""
    cuda = torch.cuda.is_available()
    if device == "auto":
        return torch.device("cuda" if cuda else "cpu")
    if device.startswith("cuda") and not cuda:
        raise BackendUnavailable(f"{what}: device = {device!r} but torch.cuda.is_available() is False")
    return torch.device(device)


def autocast_dtype(torch, device):
    """What the upstream runs under on a GPU: bf16 from compute capability 8 on, else fp16;
    ``None`` (fp32, no autocast) on CPU."""
    if device.type != "cuda":
        return None
    return torch.bfloat16 if torch.cuda.get_device_capability(device)[0] >= 8 else torch.float16


def to_numpy(x):
    """A torch tensor (any device, any float type) or an array as a float32 numpy array."""
    import numpy as np

    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    return np.asarray(x, dtype=np.float32)


def is_out_of_memory(error):
    """True for CUDA's out-of-memory error (``torch.cuda.OutOfMemoryError``, or the older
    ``RuntimeError: CUDA out of memory``), and for the stand-ins' ``OutOfMemoryError``."""
    if type(error).__name__ == "OutOfMemoryError":
        return True
    return isinstance(error, RuntimeError) and "out of memory" in str(error).lower()


def release_cuda_memory():
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        torch.cuda.empty_cache()


def load_torch_model(what, torch, cls, make, weights, hf_repo, base_dir, strict=True):
    """The upstream model, from a local checkpoint (``weights``: a ``.safetensors`` / ``.pth``
    file whose state dict goes into ``make()``, or a folder ``cls.from_pretrained`` reads) or
    from the user's own Hugging Face cache (``hf_repo``, ``local_files_only``). The weights are
    checked before the model is built."""
    if weights:
        path = resolve_weights(weights, base_dir, what)
        if os.path.isdir(path):
            return cls.from_pretrained(path)
        model = make()
        model.load_state_dict(load_state_dict_file(torch, path), strict=strict)
        return model
    if hf_repo:
        try:
            return cls.from_pretrained(hf_repo, local_files_only=True)
        except Exception as e:  # noqa: BLE001 - huggingface_hub raises several types
            raise BackendUnavailable(f"{what}: {hf_repo} is not in the local Hugging Face cache ({e})") from e
    raise BackendUnavailable(f"{what}: set [local.options] weights (a local checkpoint) or hf_repo (already cached)")


def run_under_autocast(torch, dtype, fn):
    """``fn()`` without gradients, under CUDA autocast to ``dtype`` when given."""
    with torch.no_grad():
        if dtype is None:
            return fn()
        with torch.amp.autocast("cuda", dtype=dtype):
            return fn()
