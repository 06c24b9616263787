"""Building blocks of the ``baku_sbr`` policy: augmentation, image encoders, GPT trunk, action heads and
temporal ensembling."""

from __future__ import annotations

import math
from collections import deque

import torch
import torch.nn.functional as F  # noqa: N812
import torchvision
from torch import Tensor, nn

from lerobot_sbr.frozen_encoders import imagenet_stats

RESNET18_STAGE_CHANNELS = (64, 128, 256, 512)


# ------------------------------------------------------------------------------------------------------
# Augmentation
# ------------------------------------------------------------------------------------------------------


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


# ------------------------------------------------------------------------------------------------------
# Image encoders
# ------------------------------------------------------------------------------------------------------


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


# ------------------------------------------------------------------------------------------------------
# Trunk
# ------------------------------------------------------------------------------------------------------


class CausalSelfAttentionBlock(nn.Module):
    """A pre-norm GPT block: causal multi-head self-attention and a GELU feed-forward, with residuals."""

    def __init__(self, dim: int, n_heads: int, dim_feedforward: int, dropout: float):
        super().__init__()
        self.n_heads = n_heads
        self.dropout = dropout
        self.ln1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)
        self.ln2 = nn.LayerNorm(dim)
        self.fc1 = nn.Linear(dim, dim_feedforward)
        self.fc2 = nn.Linear(dim_feedforward, dim)

    def forward(self, x: Tensor) -> Tensor:
        b, length, dim = x.shape
        p = self.dropout if self.training else 0.0
        # Functional calls (not submodule calls): the block is overhead-bound at inference on CPU.
        h = F.layer_norm(x, (dim,), self.ln1.weight, self.ln1.bias, self.ln1.eps)
        q, k, v = F.linear(h, self.qkv.weight, self.qkv.bias).view(b, length, 3, self.n_heads, -1).unbind(2)
        attn = F.scaled_dot_product_attention(
            q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), is_causal=True, dropout_p=p
        )
        h = F.linear(attn.transpose(1, 2).reshape(b, length, dim), self.out.weight, self.out.bias)
        x = x + (F.dropout(h, p, training=True) if p > 0 else h)
        h = F.layer_norm(x, (dim,), self.ln2.weight, self.ln2.bias, self.ln2.eps)
        h = F.linear(F.gelu(F.linear(h, self.fc1.weight, self.fc1.bias)), self.fc2.weight, self.fc2.bias)
        return x + (F.dropout(h, p, training=True) if p > 0 else h)


class GPTTrunk(nn.Module):
    """A causal transformer over a token sequence with learned positional embeddings."""

    def __init__(
        self, dim: int, n_layers: int, n_heads: int, dim_feedforward: int, dropout: float, max_len: int
    ):
        super().__init__()
        self.pos_emb = nn.Parameter(torch.zeros(1, max_len, dim))
        self.drop = nn.Dropout(dropout)
        self.blocks = nn.ModuleList(
            CausalSelfAttentionBlock(dim, n_heads, dim_feedforward, dropout) for _ in range(n_layers)
        )
        self.ln_f = nn.LayerNorm(dim)
        nn.init.normal_(self.pos_emb, std=0.02)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.normal_(module.weight, std=0.02)
                nn.init.zeros_(module.bias)

    def forward(self, tokens: Tensor) -> Tensor:
        """``(B, L, dim)`` -> ``(B, L, dim)``; position ``i`` attends to positions ``<= i``."""
        x = self.drop(tokens + self.pos_emb[:, : tokens.shape[1]])
        for block in self.blocks:
            x = block(x)
        return self.ln_f(x)


def mlp(in_dim: int, hidden_dim: int, out_dim: int, n_hidden: int) -> nn.Sequential:
    """``n_hidden`` ReLU layers of width ``hidden_dim`` followed by a linear output layer."""
    layers: list[nn.Module] = []
    dim = in_dim
    for _ in range(n_hidden):
        layers += [nn.Linear(dim, hidden_dim), nn.ReLU()]
        dim = hidden_dim
    layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)


# ------------------------------------------------------------------------------------------------------
# Action heads
# ------------------------------------------------------------------------------------------------------


class DeterministicHead(nn.Module):
    """An MLP from the action token to a flattened action chunk; loss MSE or L1 over non-padded actions."""

    def __init__(
        self, in_dim: int, hidden_dim: int, n_hidden: int, chunk_size: int, action_dim: int, loss: str
    ):
        super().__init__()
        self.chunk_size, self.action_dim, self.loss = chunk_size, action_dim, loss
        self.net = mlp(in_dim, hidden_dim, chunk_size * action_dim, n_hidden)

    def forward(self, features: Tensor) -> Tensor:
        """Predicted chunks ``(B, chunk_size, action_dim)``."""
        return self.net(features).view(-1, self.chunk_size, self.action_dim)

    def per_sample_loss(self, prediction: Tensor, actions: Tensor, valid: Tensor) -> Tensor:
        """Mean error over the valid (non-padded) actions of each sample, ``(B,)``.

        Args:
            prediction: ``(B, S, A)`` from :meth:`forward`.
            actions: Targets ``(B, S, A)``.
            valid: ``(B, S)`` boolean, False for padding past the episode end.
        """
        err = (prediction - actions).square() if self.loss == "mse" else (prediction - actions).abs()
        mask = valid.unsqueeze(-1).to(err.dtype)
        return (err * mask).sum((1, 2)) / (mask.sum((1, 2)) * self.action_dim).clamp_min(1.0)

    def act(self, prediction: Tensor) -> Tensor:
        """The chunk to execute, ``(B, S, A)``."""
        return prediction


class GMMHead(nn.Module):
    """A Gaussian mixture over the flattened action chunk (diagonal components, robomimic / BAKU style).

    The loss is the negative log-likelihood of the valid (non-padded) actions of each sample, i.e. the
    mixture's exact marginal over those dimensions, divided by the chunk's total dimension.
    """

    def __init__(
        self,
        in_dim: int,
        hidden_dim: int,
        n_hidden: int,
        chunk_size: int,
        action_dim: int,
        modes: int,
        min_std: float,
        inference: str,
    ):
        super().__init__()
        self.chunk_size, self.action_dim, self.modes = chunk_size, action_dim, modes
        self.min_std, self.inference = min_std, inference
        self.dim = chunk_size * action_dim
        self.net = mlp(in_dim, hidden_dim, modes * (2 * self.dim + 1), n_hidden)

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Mixture parameters: logits ``(B, K)``, means and standard deviations ``(B, K, S*A)``."""
        out = self.net(features)
        logits = out[:, : self.modes]
        means, raw_std = out[:, self.modes :].view(-1, self.modes, 2, self.dim).unbind(2)
        return logits, means, F.softplus(raw_std) + self.min_std

    def per_sample_loss(
        self, prediction: tuple[Tensor, Tensor, Tensor], actions: Tensor, valid: Tensor
    ) -> Tensor:
        """``-log p(a | s)`` of each sample's valid actions over the chunk dimension, ``(B,)``."""
        logits, means, stds = prediction
        target = actions.reshape(actions.shape[0], 1, self.dim)
        mask = valid.unsqueeze(-1).expand(-1, -1, self.action_dim).reshape(-1, 1, self.dim).to(means.dtype)
        log_normal = -0.5 * ((target - means) / stds).square() - stds.log() - 0.5 * math.log(2 * math.pi)
        log_prob = torch.logsumexp(logits.log_softmax(-1) + (log_normal * mask).sum(-1), dim=-1)
        return -log_prob / self.dim

    def act(self, prediction: tuple[Tensor, Tensor, Tensor]) -> Tensor:
        """The chunk to execute: the most likely component's mean, or a sample of the mixture."""
        logits, means, stds = prediction
        if self.inference == "mode":
            k = logits.argmax(-1)
        else:
            k = torch.distributions.Categorical(logits=logits).sample()
        rows = torch.arange(means.shape[0], device=means.device)
        chunk = means[rows, k]
        if self.inference == "sample":
            chunk = chunk + stds[rows, k] * torch.randn_like(chunk)
        return chunk.view(-1, self.chunk_size, self.action_dim)


# ------------------------------------------------------------------------------------------------------
# Temporal ensembling
# ------------------------------------------------------------------------------------------------------


class TemporalEnsembler:
    """Temporal ensembling of action chunks (ACT, Zhao et al. 2023; BAKU).

    At step ``t`` the chunks predicted at steps ``t - n + 1 .. t`` (``n <= chunk_size``) each hold an action
    for step ``t``; they are averaged with weights ``w_i = exp(-coeff * i)``, ``i = 0`` the oldest chunk,
    normalised to sum to one.

    Args:
        coeff: ``coeff`` of the weights; positive favours older predictions.
        chunk_size: Actions per chunk.
    """

    def __init__(self, coeff: float, chunk_size: int):
        self.coeff = coeff
        self.chunk_size = chunk_size
        self.reset()

    def reset(self) -> None:
        """Forgets all chunks (call at the start of an episode)."""
        self._chunks: deque[Tensor] = deque(maxlen=self.chunk_size)

    def update(self, chunk: Tensor) -> Tensor:
        """Adds the chunk ``(B, chunk_size, A)`` predicted at this step and returns the action ``(B, A)``."""
        self._chunks.append(chunk)
        n = len(self._chunks)
        # The i-th stored chunk (oldest first) was predicted n - 1 - i steps ago.
        candidates = torch.stack([c[:, n - 1 - i] for i, c in enumerate(self._chunks)], dim=1)  # (B, n, A)
        weights = torch.exp(-self.coeff * torch.arange(n, device=chunk.device, dtype=chunk.dtype))
        return (candidates * (weights / weights.sum()).view(1, n, 1)).sum(1)
