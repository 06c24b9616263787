"""The world model of paper eq. 2-3: encoder, latent dynamics and decoder."""

from __future__ import annotations

import torch
from torch import nn


def _mlp(in_dim: int, hidden_dim: int, out_dim: int, num_layers: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    dim = in_dim
    for _ in range(num_layers):
        layers += [nn.Linear(dim, hidden_dim), nn.LayerNorm(hidden_dim), nn.Mish()]
        dim = hidden_dim
    layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)


class WorldModel(nn.Module):
    """Encoder ``z = q(s)``, dynamics ``z' = d(z, a)`` and decoder ``s = p(z)``, all small MLPs.

    Args:
        state_dim: Width of the (standardised) state vector.
        action_dim: Width of the action vector.
        latent_dim: Width of the latent ``z``.
        hidden_dim: Width of the hidden layers.
        num_layers: Hidden layers per MLP.
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        latent_dim: int = 32,
        hidden_dim: int = 256,
        num_layers: int = 2,
    ):
        super().__init__()
        self.encoder = _mlp(state_dim, hidden_dim, latent_dim, num_layers)
        self.dynamics = _mlp(latent_dim + action_dim, hidden_dim, latent_dim, num_layers)
        self.decoder = _mlp(latent_dim, hidden_dim, state_dim, num_layers)

    def encode(self, states: torch.Tensor) -> torch.Tensor:
        """Returns ``q(s)`` for states of shape (..., state_dim)."""
        return self.encoder(states)

    def step(self, latents: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Returns the predicted next latent ``d(z, a)``."""
        return self.dynamics(torch.cat([latents, actions], dim=-1))

    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """Returns the reconstructed state ``p(z)``."""
        return self.decoder(latents)

    def loss(
        self, states: torch.Tensor, actions: torch.Tensor, lam: float, use_dynamics: bool = True
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Paper eq. 3 on a batch of windows.

        A window holds H+1 consecutive frames ``s_0..s_H`` and their actions ``a_0..a_H``. From
        ``ẑ_0 = q(s_0)`` the dynamics roll out ``ẑ_{t+1} = d(ẑ_t, a_t)`` for t = 0..H-1; the latent term
        ``λ^t ||ẑ_{t+1} - sg(q(s_{t+1}))||²`` compares each prediction with the stop-gradient encoding of the
        real next state, and the reconstruction term ``λ^t ||s_t - p(q(s_t))||²`` covers every frame t = 0..H.
        Squared norms are summed over dimensions and averaged over the batch.

        Args:
            states: Shape (B, H+1, state_dim).
            actions: Shape (B, H+1, action_dim); the last action is unused.
            lam: The decay λ in (0, 1].
            use_dynamics: False trains a plain autoencoder (reconstruction term only).

        Returns:
            The scalar loss and its two parts as floats.
        """
        horizon = states.shape[1] - 1
        decay = lam ** torch.arange(horizon + 1, device=states.device, dtype=states.dtype)
        latents = self.encode(states)
        recon = ((self.decode(latents) - states) ** 2).sum(-1).mean(0)
        recon_loss = (decay * recon).sum()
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
