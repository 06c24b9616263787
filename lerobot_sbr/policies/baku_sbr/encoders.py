"""Image encoders of the ``baku_sbr`` policy: BAKU's ResNet-18 with spatial softmax, and R3M."""

from __future__ import annotations

import torch
import torchvision
from torch import Tensor, nn

from lerobot_sbr.frozen_encoders import imagenet_stats

RESNET18_STAGE_CHANNELS = (64, 128, 256, 512)


class SpatialSoftmax(nn.Module):
    """Spatial soft-argmax (Levine et al. 2016): a 1x1 convolution to ``K`` keypoint maps, a softmax over
    each map, and the expected ``(x, y)`` in [-1, 1] of each; returns ``(N, 2 K)``."""

    def __init__(self, in_channels: int, num_keypoints: int):
        super().__init__()
        # The 1x1 convolution as a linear layer over channels (one matrix product, faster on CPU).
        self.keypoints = nn.Linear(in_channels, num_keypoints)
        self.num_keypoints = num_keypoints

    def forward(self, features: Tensor) -> Tensor:
        n, c, h, w = features.shape
        logits = self.keypoints(features.permute(0, 2, 3, 1).reshape(n, h * w, c))  # (N, H*W, K)
        maps = logits.softmax(dim=1)
        ys = torch.linspace(-1.0, 1.0, h, device=features.device, dtype=maps.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=features.device, dtype=maps.dtype)
        grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1).view(h * w, 2)  # (H*W, 2) as (x, y)
        return (maps.transpose(1, 2) @ grid).reshape(n, 2 * self.num_keypoints)


class BakuResNetEncoder(nn.Module):
    """BAKU's image encoder: a ResNet-18 trained from scratch with GroupNorm, cut after ``stages`` residual
    stages, optional FiLM after every residual block, and a spatial-softmax head to one token per image.

    Args:
        token_dim: Output width.
        stages: Residual stages kept (1-4).
        channels_per_group: GroupNorm channels per group.
        num_keypoints: Spatial-softmax keypoints.
        film_dim: Width of the conditioning vector for FiLM; None disables FiLM.
    """

    def __init__(
        self,
        token_dim: int,
        stages: int = 2,
        channels_per_group: int = 16,
        num_keypoints: int = 64,
        film_dim: int | None = None,
    ):
        super().__init__()

        def group_norm(channels: int) -> nn.GroupNorm:
            return nn.GroupNorm(max(1, channels // channels_per_group), channels)

        resnet = torchvision.models.resnet18(weights=None, norm_layer=group_norm)
        self.stem = nn.Sequential(resnet.conv1, resnet.bn1, resnet.relu, resnet.maxpool)
        layers = [resnet.layer1, resnet.layer2, resnet.layer3, resnet.layer4][:stages]
        self.blocks = nn.ModuleList(block for layer in layers for block in layer)
        self.film = None
        if film_dim is not None:
            self.film = nn.ModuleList(
                nn.Linear(film_dim, 2 * block.conv2.out_channels) for block in self.blocks
            )
            for layer in self.film:  # FiLM starts as the identity.
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)
        out_channels = RESNET18_STAGE_CHANNELS[stages - 1]
        self.pool = SpatialSoftmax(out_channels, num_keypoints)
        self.proj = nn.Linear(2 * num_keypoints, token_dim)
        mean, std = imagenet_stats()
        self.register_buffer("mean", mean, persistent=False)
        self.register_buffer("std", std, persistent=False)

    def forward(self, images: Tensor, film_cond: Tensor | None = None) -> Tensor:
        """Tokens ``(N, token_dim)`` of RGB images ``(N, 3, H, W)`` in [0, 1].

        Args:
            images: The images.
            film_cond: ``(N, film_dim)`` conditioning vectors when FiLM is on.
        """
        # channels_last is markedly faster for these convolutions on CPU (oneDNN).
        x = self.stem(((images - self.mean) / self.std).contiguous(memory_format=torch.channels_last))
        for i, block in enumerate(self.blocks):
            x = block(x)
            if self.film is not None and film_cond is not None:
                gamma, beta = self.film[i](film_cond).unsqueeze(-1).unsqueeze(-1).chunk(2, dim=1)
                x = x * (1 + gamma) + beta
        return self.proj(self.pool(x))


class R3MImageEncoder(nn.Module):
    """An R3M ResNet (:mod:`lerobot_sbr.frozen_encoders`), frozen or fine-tuned, projected to ``token_dim``.

    Args:
        variant: ``r3m18``, ``r3m34`` or ``r3m50``.
        weights: R3M weights (local file or hub repo id; None: the variant's default repo).
        token_dim: Output width.
        freeze: Keep R3M in eval mode without gradients.
        load_weights: Load the R3M weights now; False builds the architecture only, for a checkpoint whose
            state dict holds them.
    """

    def __init__(self, variant: str, weights: str | None, token_dim: int, freeze: bool, load_weights: bool):
        super().__init__()
        from lerobot_sbr import frozen_encoders as r3m

        if load_weights:
            self.r3m = r3m.load_r3m(variant, weights)
        else:
            arch, dim = r3m.R3M_VARIANTS[variant]
            self.r3m = r3m.FrozenImageEncoder(arch, dim)
        self.freeze = freeze
        if freeze:
            self.r3m.requires_grad_(False)
            self.r3m.eval()
        out_dim = self.r3m.out_dim
        self.proj = nn.Identity() if out_dim == token_dim else nn.Linear(out_dim, token_dim)

    def train(self, mode: bool = True) -> R3MImageEncoder:
        super().train(mode)
        if self.freeze:
            self.r3m.eval()
        return self

    def forward(self, images: Tensor, film_cond: Tensor | None = None) -> Tensor:
        """Tokens ``(N, token_dim)`` of RGB images ``(N, 3, H, W)`` in [0, 1] (``film_cond`` is unused)."""
        if self.freeze:
            with torch.no_grad():
                features = self.r3m(images * 255.0)
        else:
            features = self.r3m(images * 255.0)
        return self.proj(features)
