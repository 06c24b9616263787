"""The shared MLP builder builds, module for module, the networks the engine built by hand before."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from lerobot_sbr.engine.ilid import IlidConfig, train_discriminator
from lerobot_sbr.engine.layers import mlp
from lerobot_sbr.engine.world_model import WorldModel


def hand_built_discriminator(dim: int, hidden: int) -> nn.Sequential:
    """The discriminator as ilid.py wrote it out before it used :func:`mlp`."""
    return nn.Sequential(
        nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1)
    )


def hand_built_world_model_mlp(in_dim: int, hidden: int, out_dim: int, num_layers: int) -> nn.Sequential:
    """The world model's MLP as world_model.py built it before it used :func:`mlp`."""
    layers: list[nn.Module] = []
    dim = in_dim
    for _ in range(num_layers):
        layers += [nn.Linear(dim, hidden), nn.LayerNorm(hidden), nn.ReLU()]
        dim = hidden
    layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)


def assert_same_seeded_network(built: nn.Module, expected: nn.Module, in_dim: int) -> None:
    assert repr(built) == repr(expected)
    assert list(built.state_dict()) == list(expected.state_dict())
    for key, value in expected.state_dict().items():
        torch.testing.assert_close(built.state_dict()[key], value, rtol=0, atol=0)
    x = torch.randn(5, in_dim, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(built(x), expected(x), rtol=0, atol=0)


def test_mlp_without_layer_norm_is_the_old_discriminator():
    torch.manual_seed(0)
    expected = hand_built_discriminator(3, 16)
    torch.manual_seed(0)
    assert_same_seeded_network(mlp(3, 16, 1, num_layers=2, layer_norm=False), expected, 3)


@pytest.mark.parametrize("num_layers", [0, 1, 2, 3])
def test_mlp_is_the_old_world_model_mlp(num_layers):
    torch.manual_seed(0)
    expected = hand_built_world_model_mlp(6, 8, 4, num_layers)
    torch.manual_seed(0)
    built = mlp(6, 8, 4, num_layers)
    assert_same_seeded_network(built, expected, 6)
    assert isinstance(built[-1], nn.Linear) and built[-1].out_features == 4


def test_models_use_the_shared_builder():
    torch.manual_seed(0)
    model = WorldModel(5, 2, latent_dim=3, hidden_dim=8, num_layers=2)
    torch.manual_seed(0)
    encoder = hand_built_world_model_mlp(5, 8, 3, 2)
    assert list(model.encoder.state_dict()) == list(encoder.state_dict())
    torch.testing.assert_close(model.encoder[0].weight, encoder[0].weight, rtol=0, atol=0)
    rng = np.random.default_rng(0)
    config = IlidConfig(steps=0, hidden_dim=16)
    disc = train_discriminator(rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), config, progress=False)
    torch.manual_seed(config.seed)
    assert_same_seeded_network(disc, hand_built_discriminator(3, 16).eval(), 3)
