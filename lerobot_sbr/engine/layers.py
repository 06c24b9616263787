"""Network building blocks shared by the engine's models."""

from __future__ import annotations

from torch import nn


def mlp(
    in_dim: int, hidden_dim: int, out_dim: int, num_layers: int, layer_norm: bool = True
) -> nn.Sequential:
    """A multilayer perceptron: ``num_layers`` hidden blocks, then a linear output layer.

    Each hidden block is ``Linear, LayerNorm, ReLU`` (``Linear, ReLU`` without ``layer_norm``). Layers are
    created in order, so under one torch seed the same arguments give the same weights.

    Args:
        in_dim: Input width.
        hidden_dim: Width of every hidden layer.
        out_dim: Output width.
        num_layers: Number of hidden blocks (0 gives a single linear layer).
        layer_norm: Put a LayerNorm between each hidden Linear and its ReLU.

    Returns:
        The network, an ``nn.Sequential`` whose last module is the output ``nn.Linear``.
    """
    layers: list[nn.Module] = []
    dim = in_dim
    for _ in range(num_layers):
        layers.append(nn.Linear(dim, hidden_dim))
        if layer_norm:
            layers.append(nn.LayerNorm(hidden_dim))
        layers.append(nn.ReLU())
        dim = hidden_dim
    layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)
