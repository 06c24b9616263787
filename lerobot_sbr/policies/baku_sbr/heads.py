"""Action heads of the ``baku_sbr`` policy (deterministic MLP, Gaussian mixture) and their MLP."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn


def mlp(in_dim: int, hidden_dim: int, out_dim: int, n_hidden: int) -> nn.Sequential:
    """``n_hidden`` ReLU layers of width ``hidden_dim`` followed by a linear output layer."""
    layers: list[nn.Module] = []
    dim = in_dim
    for _ in range(n_hidden):
        layers += [nn.Linear(dim, hidden_dim), nn.ReLU()]
        dim = hidden_dim
    layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)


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
