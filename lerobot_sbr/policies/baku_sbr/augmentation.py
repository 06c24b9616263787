"""Training augmentation of the ``baku_sbr`` policy's camera frames: random shift and colour jitter."""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor


def random_shift(images: Tensor, pad: int) -> Tensor:
    """Random-shift augmentation (DrQ): replicate-pads by ``pad`` pixels, then crops back at a random offset.

    Args:
        images: ``(N, C, H, W)``.
        pad: Padding in pixels; each image gets its own integer offset in ``[0, 2 pad]`` per axis.
    """
    if pad <= 0:
        return images
    n, _, h, w = images.shape
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    dy = torch.randint(0, 2 * pad + 1, (n, 1, 1), device=images.device)
    dx = torch.randint(0, 2 * pad + 1, (n, 1, 1), device=images.device)
    rows = torch.arange(h, device=images.device).view(1, h, 1) + dy
    cols = torch.arange(w, device=images.device).view(1, 1, w) + dx
    batch = torch.arange(n, device=images.device).view(n, 1, 1)
    # (N, H+2p, W+2p, C)[batch, rows, cols] -> (N, H, W, C)
    return padded.permute(0, 2, 3, 1)[batch, rows, cols].permute(0, 3, 1, 2).contiguous()


def color_jitter(images: Tensor, strength: float) -> Tensor:
    """Per-image random brightness, contrast and saturation, factors drawn from ``[1 - s, 1 + s]``.

    Args:
        images: RGB ``(N, 3, H, W)`` in [0, 1]; the result is clamped to [0, 1].
        strength: ``s``; 0 returns the input.
    """
    if strength <= 0:
        return images
    n = images.shape[0]

    def factor() -> Tensor:
        return torch.empty(n, 1, 1, 1, device=images.device).uniform_(1 - strength, 1 + strength)

    luma = torch.tensor([0.299, 0.587, 0.114], device=images.device, dtype=images.dtype).view(1, 3, 1, 1)
    x = images * factor()
    mean = (x * luma).sum(1, keepdim=True).mean((2, 3), keepdim=True)
    x = (x - mean) * factor() + mean
    gray = (x * luma).sum(1, keepdim=True)
    x = (x - gray) * factor() + gray
    return x.clamp(0.0, 1.0)
