"""Frozen image encoders: R3M (ResNet-18/34/50) and ImageNet ResNet-18, with strict weight loading.

R3M (Nair et al. 2022) is a torchvision ResNet with the classifier removed. The module here takes RGB floats
in [0, 255] of any size, resizes them to 224x224, divides by 255 and applies the ImageNet normalisation
itself, as R3M does. Weights come from a Hugging Face model repo (``surajnair/r3m-18`` holds a
``pytorch_model.bin`` with ``convnet.*`` keys) or a local file in that layout or in the original release
layout (``{"r3m": {"module.convnet.*": ...}}`` plus language-head keys, which are dropped). Nothing is ever
downloaded silently in place of missing weights: a clear error names the alternatives.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import torch
import torchvision
from lerobot.utils.constants import IMAGENET_STATS
from torch import nn
from torch.nn import functional as F  # noqa: N812

from lerobot_sbr.errors import SBRError

logger = logging.getLogger(__name__)

R3M_VARIANTS = {"r3m18": ("resnet18", 512), "r3m34": ("resnet34", 512), "r3m50": ("resnet50", 2048)}
R3M_HUB_REPOS = {"r3m18": "surajnair/r3m-18", "r3m34": "surajnair/r3m-34", "r3m50": "surajnair/r3m-50"}
HUB_WEIGHTS_FILE = "pytorch_model.bin"
INPUT_SIZE = 224
RESNET18_IMAGENET_FILE = "resnet18-f37072fd.pth"

_NO_WEIGHTS_FIX = (
    "Pass a local weights file with --r3m-weights PATH, or use --image-features scratch (a small encoder "
    "trained with the world model, fully offline) or --image-features none (no camera features)."
)


def imagenet_stats() -> tuple[torch.Tensor, torch.Tensor]:
    """LeRobot's ``IMAGENET_STATS`` as mean and std tensors of shape (1, 3, 1, 1)."""
    return (
        torch.tensor(IMAGENET_STATS["mean"]).view(1, 3, 1, 1),
        torch.tensor(IMAGENET_STATS["std"]).view(1, 3, 1, 1),
    )


def resize_frames(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """lerobot-sbr's one frame resize: bilinear, antialiased, ``align_corners=False``.

    Args:
        images: Floating-point frames ``(..., C, H, W)`` with at least one leading (batch) dimension.
        size: ``(height, width)`` of the result.

    Returns:
        ``(..., C, height, width)``; ``images`` itself when it already has that size.
    """
    size = (int(size[0]), int(size[1]))
    if tuple(images.shape[-2:]) == size:
        return images
    flat = images.flatten(0, -4)  # (N, C, H, W)
    out = F.interpolate(flat, size=size, mode="bilinear", antialias=True, align_corners=False)
    return out.unflatten(0, images.shape[:-3])


def resize_uint8_frames(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """:func:`resize_frames` for uint8 frames, returning uint8: on the CPU, PyTorch's vectorised uint8 kernel
    in the frames' own memory layout, several times faster than converting to float; it differs from the
    float resize rounded by at most one level. The kernel works in channels-last memory: frames decoded by
    torchcodec are already laid out so (:func:`~lerobot_sbr.datasets.camera_frames.decode_video`), and
    there it is 5x faster than on contiguous NCHW frames (0.13 against 0.67 ms for a 480x640 frame, one
    thread), with the same result bit for bit; converting NCHW frames first would cost more than it saves.
    Elsewhere the float resize, rounded.

    Args:
        images: uint8 frames ``(N, C, H, W)``.
        size: ``(height, width)`` of the result.

    Returns:
        uint8 ``(N, C, height, width)``, contiguous.
    """
    size = (int(size[0]), int(size[1]))
    if tuple(images.shape[-2:]) == size:
        return images.contiguous()
    if images.device.type != "cpu":
        return resize_frames(images.float(), size).round().clamp(0, 255).to(torch.uint8)
    out = F.interpolate(images, size=size, mode="bilinear", antialias=True, align_corners=False)
    return out.contiguous()


class FrozenImageEncoder(nn.Module):
    """A ResNet trunk with ``fc = Identity`` and R3M's input handling.

    Args:
        arch: torchvision architecture name (resnet18, resnet34, resnet50).
        out_dim: Feature width (512 or 2048).
        input_size: Side the frames are resized to before the trunk.
    """

    def __init__(self, arch: str, out_dim: int, input_size: int = INPUT_SIZE):
        super().__init__()
        self.convnet = getattr(torchvision.models, arch)(weights=None)
        self.convnet.fc = nn.Identity()
        self.out_dim = out_dim
        self.input_size = input_size
        mean, std = imagenet_stats()
        self.register_buffer("mean", mean, persistent=False)
        self.register_buffer("std", std, persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Features of RGB frames ``(B, 3, H, W)`` with values in [0, 255]; returns ``(B, out_dim)``."""
        x = resize_frames(images.float(), (self.input_size, self.input_size))
        x = (x / 255.0 - self.mean) / self.std
        return self.convnet(x)


def _read_checkpoint(path: Path) -> dict:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise SBRError(
            f"{path} is not a PyTorch checkpoint that can be loaded safely ({type(e).__name__}: "
            f"{e}). {_NO_WEIGHTS_FIX}"
        ) from e
    if not isinstance(obj, dict):
        raise SBRError(f"{path} holds a {type(obj).__name__}, not a state dict. {_NO_WEIGHTS_FIX}")
    return obj


def convnet_state_dict(checkpoint: dict, source: str) -> dict[str, torch.Tensor]:
    """Extracts the ResNet trunk's weights from an R3M checkpoint in either layout.

    Args:
        checkpoint: ``{"convnet.<k>": ...}`` (hub layout) or ``{"r3m": {"module.convnet.<k>": ...}}``
            (original release); other keys (the language head) are dropped.
        source: Where it came from, for messages.

    Returns:
        A state dict for the torchvision ResNet (keys without the prefix).
    """
    inner = checkpoint.get("r3m", checkpoint)
    if not isinstance(inner, dict):
        raise SBRError(f"{source}: the 'r3m' entry is not a state dict. {_NO_WEIGHTS_FIX}")
    out = {}
    for key, value in inner.items():
        for prefix in ("module.convnet.", "convnet."):
            if key.startswith(prefix):
                out[key[len(prefix) :]] = value
                break
    if not out:
        raise SBRError(
            f"{source} has no 'convnet.*' (or 'r3m' -> 'module.convnet.*') weights; it is not an R3M "
            f"checkpoint. {_NO_WEIGHTS_FIX}"
        )
    return {k: v for k, v in out.items() if not k.startswith("fc.")}


def load_strict(model: nn.Module, state_dict: dict[str, torch.Tensor], source: str) -> None:
    """Loads ``state_dict`` with torch's strict checks, raising :class:`SBRError` with what they found.

    Torch hands the missing and unexpected keys to load post-hooks even when the strict load then raises,
    so they are taken from there; shape mismatches only exist as lines of its ``RuntimeError``.
    """
    found: dict[str, list[str]] = {}

    def keep_keys(_module: nn.Module, keys) -> None:
        found.update(missing=list(keys.missing_keys), unexpected=list(keys.unexpected_keys))

    handle = model.register_load_state_dict_post_hook(keep_keys)
    try:
        model.load_state_dict(state_dict, strict=True)
    except RuntimeError as e:
        raise SBRError(
            f"The weights in {source} do not fit this architecture: {_load_errors(found, e)}. Check "
            f"that the file matches the chosen --image-features variant. {_NO_WEIGHTS_FIX}"
        ) from e
    finally:
        handle.remove()


def _load_errors(found: dict[str, list[str]], error: RuntimeError) -> str:
    """A one-line summary of a failed strict ``load_state_dict``: missing, unexpected, wrong shapes."""
    lines = [line.strip() for line in str(error).splitlines()[1:]]
    wrong = [line.removeprefix("size mismatch for ") for line in lines if line.startswith("size mismatch")]
    missing, unexpected = found.get("missing", []), found.get("unexpected", [])
    detail = []
    if missing:
        detail.append(f"missing {len(missing)} key(s), e.g. {missing[:3]}")
    if unexpected:
        detail.append(f"{len(unexpected)} unexpected key(s), e.g. {unexpected[:3]}")
    if wrong:
        detail.append(f"{len(wrong)} wrong shape(s), e.g. {wrong[0].rstrip('.')}")
    return "; ".join(detail) or " ".join(lines) or str(error)


def resolve_r3m_weights(variant: str, weights: str | None) -> Path:
    """Finds the weights file: a local path, or a hub repo id (default: the variant's R3M repo)."""
    if weights is not None and Path(weights).expanduser().exists():
        return Path(weights).expanduser()
    repo_id = weights or R3M_HUB_REPOS[variant]
    if weights is not None and (weights.startswith((".", "/", "~")) or weights.count("/") != 1):
        raise SBRError(f"R3M weights file {weights} does not exist. {_NO_WEIGHTS_FIX}")
    try:
        from huggingface_hub import hf_hub_download

        return Path(hf_hub_download(repo_id, HUB_WEIGHTS_FILE))
    except Exception as e:
        raise SBRError(
            f"Could not get R3M weights '{HUB_WEIGHTS_FILE}' from the hub repo {repo_id} "
            f"({type(e).__name__}; offline or wrong id?). {_NO_WEIGHTS_FIX}"
        ) from e


def load_r3m(variant: str = "r3m18", weights: str | None = None) -> FrozenImageEncoder:
    """Builds an R3M encoder in eval mode with its weights loaded.

    Args:
        variant: ``r3m18``, ``r3m34`` or ``r3m50``.
        weights: A local file, a hub repo id, or None for the variant's default hub repo.
    """
    if variant not in R3M_VARIANTS:
        raise SBRError(f"Unknown R3M variant {variant!r}; choose one of {sorted(R3M_VARIANTS)}.")
    arch, dim = R3M_VARIANTS[variant]
    path = resolve_r3m_weights(variant, weights)
    model = FrozenImageEncoder(arch, dim)
    load_strict(model.convnet, convnet_state_dict(_read_checkpoint(path), str(path)), str(path))
    model.weights_path = str(path)
    return model.eval()


def resolve_resnet18_weights(weights: str | None = None) -> Path:
    """The ImageNet ResNet-18 weights file: ``weights``, or torchvision's cache (``<hub>/checkpoints``).

    Raises:
        SBRError: When the file does not exist (nothing is downloaded).
    """
    if weights is not None:
        path = Path(weights).expanduser()
    else:
        path = Path(torch.hub.get_dir()) / "checkpoints" / RESNET18_IMAGENET_FILE
    if not path.exists():
        raise SBRError(
            f"ImageNet ResNet-18 weights not found at {path}. Pass --resnet-weights PATH (a "
            f"torchvision resnet18 state dict), or use --image-features scratch or none."
        )
    return path


def load_imagenet_resnet18(weights: str | None = None) -> FrozenImageEncoder:
    """ImageNet ResNet-18 from a local file or torchvision's cache (``<hub>/checkpoints``); no download."""
    path = resolve_resnet18_weights(weights)
    model = FrozenImageEncoder("resnet18", 512)
    state = _read_checkpoint(path)
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    load_strict(model.convnet, state, str(path))
    model.weights_path = str(path)
    return model.eval()


def file_sha256(path: str | Path, limit: int | None = None) -> str:
    """SHA-256 of a file (for cache keys), cut to ``limit`` hex digits when given."""
    with open(path, "rb") as f:
        digest = hashlib.file_digest(f, "sha256").hexdigest()
    return digest[:limit] if limit else digest
