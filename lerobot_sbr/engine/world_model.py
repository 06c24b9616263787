"""The world model of paper eq. 2-3: encoder, latent dynamics and decoder."""

from __future__ import annotations

import torch
from torch import nn

from lerobot_sbr.engine.layers import mlp


class _SquaredError(torch.autograd.Function):
    """``((prediction - target) ** 2).sum(-1)`` with the gradient for ``prediction`` only, in three passes
    over the data instead of autograd's seven (sub, pow, sum; pow's backward recomputes the power): the
    frame reconstruction is the largest tensor of a training step, and on a CPU each pass over it costs as
    much as a third of the image decoder's matrix product."""

    @staticmethod
    def forward(ctx, prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        diff = prediction - target
        ctx.save_for_backward(diff)
        return torch.linalg.vecdot(diff, diff)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (diff,) = ctx.saved_tensors
        return diff * (2.0 * grad).unsqueeze(-1), None


def squared_error(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The squared error summed over the last dimension, ``((prediction - target) ** 2).sum(-1)``, with a
    gradient for ``prediction`` (``target`` is data: it gets none).

    Args:
        prediction: Shape (..., D).
        target: Shape (..., D), no gradient needed.
    """
    return _SquaredError.apply(prediction, target.detach())


class ConvImageEncoder(nn.Module):
    """A small conv net from a low-resolution RGB frame to a feature vector (the ``scratch`` image encoder).

    Args:
        size: Side of the (square) input frames.
        out_dim: Feature width.
        channels: Conv channels.
    """

    def __init__(self, size: int, out_dim: int = 64, channels: int = 32):
        super().__init__()
        # A 4x4 patchify layer first: on a CPU, full-resolution 3x3 convs cost several times more.
        patch = 4 if size >= 16 else 1
        layers: list[nn.Module] = [nn.Conv2d(3, channels, patch, stride=patch), nn.ReLU()]
        side = size // patch
        while side > 4:
            layers += [nn.Conv2d(channels, channels, 3, stride=2, padding=1), nn.ReLU()]
            side = (side + 1) // 2
        # Channels-last memory (weights here, frames in forward): oneDNN's convolutions on the CPU are
        # 10-20 % faster on it, and the results equal NCHW's up to float rounding.
        self.conv = nn.Sequential(*layers).to(memory_format=torch.channels_last)
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(channels * side * side, out_dim), nn.LayerNorm(out_dim)
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Features of normalised frames ``(B, 3, size, size)``."""
        return self.head(self.conv(images.contiguous(memory_format=torch.channels_last)))


class WorldModel(nn.Module):
    """Encoder ``z = q(s)``, dynamics ``z' = d(z, a)`` and decoder ``s = p(z)``, all small networks.

    With ``image_shape`` the state also holds low-resolution camera frames: a shared conv encoder
    (:class:`ConvImageEncoder`) feeds the encoder MLP, and a second decoder head reconstructs the frames.

    Args:
        state_dim: Width of the (standardised) state vector.
        action_dim: Width of the action vector.
        latent_dim: Width of the latent ``z``.
        hidden_dim: Width of the hidden layers.
        num_layers: Hidden layers per MLP.
        image_shape: ``(cameras, 3, size, size)`` of the frames, or None for vector states only.
        image_feature_dim: Conv feature width per camera.
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        latent_dim: int = 32,
        hidden_dim: int = 256,
        num_layers: int = 2,
        image_shape: tuple[int, int, int, int] | None = None,
        image_feature_dim: int = 64,
    ):
        super().__init__()
        self.image_shape = tuple(image_shape) if image_shape is not None else None
        image_in = 0
        if self.image_shape is not None:
            cams, _, size, _ = self.image_shape
            self.image_encoder = ConvImageEncoder(size, image_feature_dim)
            self.image_decoder = mlp(latent_dim, hidden_dim, cams * 3 * size * size, 1)
            # Start from the mean frame: a random head would make the first losses ~pixels times too large.
            nn.init.zeros_(self.image_decoder[-1].weight)
            nn.init.zeros_(self.image_decoder[-1].bias)
            image_in = cams * image_feature_dim
            self.register_buffer("image_mean", torch.zeros(cams, 1, 1, 1))
            self.register_buffer("image_scale", torch.ones(cams, 1, 1, 1))
        self.encoder = mlp(state_dim + image_in, hidden_dim, latent_dim, num_layers)
        self.dynamics = mlp(latent_dim + action_dim, hidden_dim, latent_dim, num_layers)
        self.decoder = mlp(latent_dim, hidden_dim, state_dim, num_layers)

    def set_image_stats(self, images: torch.Tensor) -> None:
        """Fits per-camera pixel statistics on uint8 frames ``(N, cameras, 3, size, size)``.

        Frames are then centred and divided by std * sqrt(pixels), so each camera's frame, like every state
        block, has an expected squared norm of 1.
        """
        x = images.float() / 255.0
        dims = (0, 2, 3, 4)
        mean = x.mean(dim=dims).view(-1, 1, 1, 1)
        std = x.std(dim=dims).clamp_min(1e-3).view(-1, 1, 1, 1)
        pixels = images.shape[2] * images.shape[3] * images.shape[4]
        self.image_mean.copy_(mean)
        self.image_scale.copy_(std * pixels**0.5)

    def normalize_images(self, images: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """uint8 frames ``(..., cameras, 3, size, size)`` to normalised floats, ``(x / 255 - mean) / scale``.

        Computed as one float conversion and two in-place passes (``x * a - b``), which equals the formula
        up to float rounding: on the CPU each pass over a batch of frames costs as much as the image MLP.

        Args:
            images: uint8 frames.
            out: A float32 tensor of the same shape to write into (its memory is reused; None allocates one).
        """
        out = images.to(torch.float32) if out is None else out.copy_(images)
        scale = 1.0 / (255.0 * self.image_scale)
        return out.mul_(scale).sub_(self.image_mean * 255.0 * scale)

    def encode(self, states: torch.Tensor, images: torch.Tensor | None = None) -> torch.Tensor:
        """Returns ``q(s)`` for states of shape (..., state_dim) and, with cameras, normalised frames of
        shape (..., cameras, 3, size, size)."""
        if self.image_shape is None:
            return self.encoder(states)
        if images is None:
            raise ValueError("This world model was trained with camera frames; pass them to encode().")
        lead = states.shape[:-1]
        feats = self.image_encoder(images.reshape(-1, *images.shape[-3:])).reshape(*lead, -1)
        return self.encoder(torch.cat([states, feats], dim=-1))

    def step(self, latents: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Returns the predicted next latent ``d(z, a)``."""
        return self.dynamics(torch.cat([latents, actions], dim=-1))

    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """Returns the reconstructed state vector ``p(z)``."""
        return self.decoder(latents)

    def loss(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        lam: float,
        use_dynamics: bool = True,
        images: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Paper eq. 3 on a batch of windows.

        A window holds H+1 consecutive frames ``s_0..s_H`` and their actions ``a_0..a_H``. From
        ``ẑ_0 = q(s_0)`` the dynamics roll out ``ẑ_{t+1} = d(ẑ_t, a_t)`` for t = 0..H-1; the latent term
        ``λ^t ||ẑ_{t+1} - sg(q(s_{t+1}))||²`` compares each prediction with the stop-gradient encoding of the
        real next state, and the reconstruction term ``λ^t ||s_t - p(q(s_t))||²`` covers every frame t = 0..H
        (camera frames included when the model has them). Squared norms are summed over dimensions and
        averaged over the batch.

        Args:
            states: Shape (B, H+1, state_dim).
            actions: Shape (B, H+1, action_dim); the last action is unused.
            lam: The decay λ in (0, 1].
            use_dynamics: False trains a plain autoencoder (reconstruction term only).
            images: Normalised frames (B, H+1, cameras, 3, size, size) when the model has cameras.

        Returns:
            The scalar loss and its two parts as floats.
        """
        horizon = states.shape[1] - 1
        decay = lam ** torch.arange(horizon + 1, device=states.device, dtype=states.dtype)
        latents = self.encode(states, images)
        recon = ((self.decode(latents) - states) ** 2).sum(-1)
        if self.image_shape is not None:
            target = images.reshape(*images.shape[:2], -1)
            recon = recon + squared_error(self.image_decoder(latents), target)
        recon_loss = (decay * recon.mean(0)).sum()
        latent_loss = torch.zeros((), device=states.device, dtype=states.dtype)
        if use_dynamics and horizon > 0:
            targets = latents[:, 1:].detach()
            z = latents[:, 0]
            errors = []
            for t in range(horizon):
                z = self.step(z, actions[:, t])
                errors.append(((z - targets[:, t]) ** 2).sum(-1).mean(0))
            latent_loss = (decay[:horizon] * torch.stack(errors)).sum()
        total = recon_loss + latent_loss
        return total, {"reconstruction": float(recon_loss.detach()), "latent": float(latent_loss.detach())}
