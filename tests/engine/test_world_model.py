"""Tests of the world model, its training and embedding, and the per-block standardisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_sbr.engine.standardize import BlockStandardizer, check_finite, standardize_actions
from lerobot_sbr.engine.world_model import WorldModel
from lerobot_sbr.engine.world_model_training import (
    WorldModelConfig,
    embed,
    encode_states,
    train_world_model,
    window_starts,
)
from lerobot_sbr.errors import ParameterError, SBRError

STATE_DIM, ACTION_DIM, EPISODES, LENGTH = 4, 2, 12, 40


def linear_system(seed=0):
    """Episodes of s_{t+1} = A s_t + B a_t + small noise, with random actions."""
    rng = np.random.default_rng(seed)
    theta = 0.2
    a_mat = np.array(
        [
            [np.cos(theta), -np.sin(theta), 0, 0],
            [np.sin(theta), np.cos(theta), 0, 0],
            [0, 0, 0.9, 0.1],
            [0, 0, 0, 0.95],
        ]
    )
    b_mat = rng.normal(size=(STATE_DIM, ACTION_DIM)) * 0.3
    states, actions = [], []
    for _ in range(EPISODES):
        s = rng.normal(size=STATE_DIM) * 2
        for _ in range(LENGTH):
            a = rng.normal(size=ACTION_DIM)
            states.append(s)
            actions.append(a)
            s = a_mat @ s + b_mat @ a + rng.normal(size=STATE_DIM) * 0.01
    return np.array(states), np.array(actions), np.repeat(np.arange(EPISODES), LENGTH)


def small_config(**overrides):
    base = {"latent_dim": 8, "hidden_dim": 64, "num_layers": 2, "horizon": 3, "steps": 300, "batch_size": 64}
    return WorldModelConfig(**{**base, **overrides})


@pytest.fixture(scope="module")
def system():
    raw, actions, ep = linear_system()
    states = BlockStandardizer.fit(raw, [STATE_DIM]).transform(raw)
    return raw, states, standardize_actions(actions), ep


@pytest.fixture(scope="module", params=["world_model", "autoencoder"])
def trained(request, system):
    raw, states, actions, ep = system
    z, model, log = embed(states, actions, ep, request.param, small_config(), progress=False)
    return request.param, z, model, log


# --------------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------------


def test_training_loss_falls(trained, system):
    mode, z, model, log = trained
    losses = np.array(log.losses)
    assert len(losses) == 300
    assert np.all(np.isfinite(losses))
    assert losses[-50:].mean() < 0.2 * losses[:10].mean()
    np.testing.assert_allclose(losses, np.add(log.reconstruction, log.latent), rtol=1e-4)
    if mode == "world_model":
        assert log.horizon == 3
        assert np.mean(log.latent[:10]) > 0
    else:
        assert log.horizon == 0
        assert log.latent == [0.0] * 300
    assert not model.training
    summary = log.to_dict()
    assert summary["horizon"] == log.horizon and summary["loss_first"] == log.losses[0]


def test_latent_neighbours_match_true_state_neighbours(trained, system):
    _, z, _, _ = trained
    raw = system[0]
    n, k = len(raw), 10
    assert z.shape == (n, 8) and z.dtype == np.float32
    rng = np.random.default_rng(1)
    queries = rng.choice(n, 60, replace=False)
    d_z = ((z[queries, None] - z[None]) ** 2).sum(-1)
    d_s = ((raw[queries, None] - raw[None]) ** 2).sum(-1)
    d_z[np.arange(len(queries)), queries] = np.inf  # exclude the query itself
    d_s[np.arange(len(queries)), queries] = np.inf
    near_z = np.argsort(d_z, axis=1)[:, :k]
    near_s = np.argsort(d_s, axis=1)[:, :k]
    overlap = np.mean([len(set(a) & set(b)) / k for a, b in zip(near_z, near_s, strict=True)])
    chance = k / (n - 1)
    assert overlap > 0.4
    assert overlap > 10 * chance
    # The same measure on embeddings whose rows are shuffled is near chance, so the check can fail.
    shuffled = z[rng.permutation(n)]
    d_r = ((shuffled[queries, None] - shuffled[None]) ** 2).sum(-1)
    d_r[np.arange(len(queries)), queries] = np.inf
    near_r = np.argsort(d_r, axis=1)[:, :k]
    assert np.mean([len(set(a) & set(b)) / k for a, b in zip(near_r, near_s, strict=True)]) < 0.15


def test_same_seed_gives_identical_embeddings(system):
    _, states, actions, ep = system
    config = small_config(steps=15, hidden_dim=32)
    z1, _, log1 = embed(states, actions, ep, "world_model", config, progress=False)
    z2, _, log2 = embed(states, actions, ep, "world_model", config, progress=False)
    np.testing.assert_array_equal(z1, z2)
    assert log1.losses == log2.losses
    z3, _, _ = embed(
        states, actions, ep, "world_model", small_config(steps=15, hidden_dim=32, seed=1), progress=False
    )
    assert not np.allclose(z1, z3)


def test_horizon_longer_than_every_episode_is_cut(system):
    _, states, actions, ep = system
    short = np.repeat(np.arange(len(ep) // 4), 4)  # episodes of 4 frames: windows of at most 4 frames
    _, log = train_world_model(states, actions, short, small_config(steps=3, horizon=10), progress=False)
    assert log.horizon == 3


def test_embed_none_returns_the_states_and_bad_modes_raise(system):
    _, states, actions, ep = system
    z, model, log = embed(states.astype(np.float64), actions, ep, "none")
    assert model is None and log is None
    assert z.dtype == np.float32
    np.testing.assert_array_equal(z, states)
    with pytest.raises(SBRError):
        embed(states, actions, ep, "vae")
    with pytest.raises(SBRError):
        train_world_model(states, actions, ep, small_config(steps=1), mode="none", progress=False)
    with pytest.raises(SBRError):
        train_world_model(states, actions[:-1], ep, small_config(steps=1), progress=False)


@pytest.mark.parametrize(
    "overrides",
    [
        {"lam": 0.0},
        {"lam": 1.5},
        {"latent_dim": 0},
        {"hidden_dim": 0},
        {"steps": 0},
        {"batch_size": 0},
        {"horizon": -1},
    ],
)
def test_bad_world_model_config_raises(overrides):
    with pytest.raises(SBRError):
        small_config(**overrides).validate()
    # Construction alone raises, naming the field; validate() re-checks a config changed afterwards.
    with pytest.raises(ParameterError) as error:
        small_config(**overrides)
    assert error.value.parameter == next(iter(overrides))
    assert "--" not in str(error.value)
    config = small_config()
    setattr(config, *next(iter(overrides.items())))
    with pytest.raises(ParameterError):
        config.validate()
    with pytest.raises(ParameterError):
        train_world_model(np.zeros((4, 1)), np.zeros((4, 1)), np.zeros(4, int), config, progress=False)


def test_embed_mode_errors_name_the_mode_parameter(system):
    _, states, actions, ep = system
    images = np.zeros((len(states), 1, 3, 8, 8), np.uint8)
    for mode, kwargs in (("vae", {}), ("none", {"images": images})):
        with pytest.raises(ParameterError) as error:
            embed(states, actions, ep, mode, **kwargs)
        assert error.value.parameter == "mode" and "--" not in str(error.value)


def test_encode_states_matches_the_encoder_and_batches():
    torch.manual_seed(0)
    model = WorldModel(5, 2, latent_dim=3, hidden_dim=16).eval()
    states = np.random.default_rng(0).normal(size=(23, 5)).astype(np.float32)
    with torch.no_grad():
        expected = model.encode(torch.from_numpy(states)).numpy()
    np.testing.assert_allclose(
        encode_states(model, states, batch_size=4, progress=False), expected, rtol=1e-5, atol=1e-5
    )  # float32 GEMMs of other shapes round differently; a batching bug is off by ~0.1
    assert encode_states(model, states[:0], progress=False).shape == (0, 3)


# --------------------------------------------------------------------------------------------------
# The loss (paper eq. 3)
# --------------------------------------------------------------------------------------------------


def test_loss_matches_equation_three():
    torch.manual_seed(0)
    model = WorldModel(5, 2, latent_dim=3, hidden_dim=16)
    states, actions, lam = torch.randn(6, 4, 5), torch.randn(6, 4, 2), 0.8  # H = 3
    total, parts = model.loss(states, actions, lam)
    with torch.no_grad():
        recon = sum(
            lam**t * ((model.decode(model.encode(states[:, t])) - states[:, t]) ** 2).sum(-1).mean()
            for t in range(4)
        )
        z = model.encode(states[:, 0])
        latent = 0.0
        for t in range(3):
            z = model.step(z, actions[:, t])
            latent = latent + lam**t * ((z - model.encode(states[:, t + 1])) ** 2).sum(-1).mean()
    assert parts["reconstruction"] == pytest.approx(float(recon), rel=1e-5)
    assert parts["latent"] == pytest.approx(float(latent), rel=1e-5)
    assert float(total.detach()) == pytest.approx(float(recon + latent), rel=1e-5)
    ae_total, ae_parts = model.loss(states, actions, lam, use_dynamics=False)
    assert ae_parts["latent"] == 0.0
    assert float(ae_total.detach()) == pytest.approx(float(recon), rel=1e-5)


def test_latent_targets_are_stop_gradient():
    # The latent term reaches s_1..s_H only through sg(q(s_{t+1})), so their gradient is the reconstruction
    # term's alone; s_0 feeds the rollout, so its gradient differs.
    torch.manual_seed(0)
    model = WorldModel(5, 2, latent_dim=3, hidden_dim=16)
    states, actions = torch.randn(4, 3, 5), torch.randn(4, 3, 2)
    grads = []
    for use_dynamics in (True, False):
        s = states.clone().requires_grad_(True)
        model.loss(s, actions, 0.9, use_dynamics=use_dynamics)[0].backward()
        grads.append(s.grad)
    torch.testing.assert_close(grads[0][:, 1:], grads[1][:, 1:])
    assert not torch.allclose(grads[0][:, 0], grads[1][:, 0])


# --------------------------------------------------------------------------------------------------
# Windows
# --------------------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(lengths=st.lists(st.integers(1, 10), min_size=1, max_size=6), horizon=st.integers(0, 8))
def test_window_starts_never_cross_an_episode_boundary(lengths, horizon):
    ep = np.concatenate([np.full(n, 10 * i + 3) for i, n in enumerate(lengths)])
    starts = window_starts(ep, horizon)
    expected = []
    offset = 0
    for n in lengths:
        expected += list(range(offset, offset + n - horizon))
        offset += n
    assert starts.tolist() == expected
    for t in starts:
        assert len(set(ep[t : t + horizon + 1].tolist())) == 1
        assert t + horizon < len(ep)


def test_window_starts_examples():
    ep = np.array([0, 0, 0, 1, 1, 2])
    assert window_starts(ep, 0).tolist() == [0, 1, 2, 3, 4, 5]
    assert window_starts(ep, 1).tolist() == [0, 1, 3]
    assert window_starts(ep, 2).tolist() == [0]
    assert window_starts(ep, 3).tolist() == []
    assert window_starts(ep, 10).tolist() == []


# --------------------------------------------------------------------------------------------------
# Standardisation
# --------------------------------------------------------------------------------------------------


def test_blocks_get_equal_expected_squared_norm():
    rng = np.random.default_rng(0)
    widths = [2, 7, 64]
    # Blocks on very different scales and offsets.
    values = np.concatenate(
        [
            rng.normal(size=(500, 2)) * 100 + 5,
            rng.normal(size=(500, 7)) * 0.01,
            rng.exponential(size=(500, 64)),
        ],
        axis=1,
    )
    std = BlockStandardizer.fit(values, widths, ["state", "env", "camera"])
    out = std.transform(values)
    assert out.dtype == np.float32 and out.shape == values.shape
    bounds = np.cumsum([0, *widths])
    norms = [
        (out[:, a:b].astype(np.float64) ** 2).sum(1).mean()
        for a, b in zip(bounds[:-1], bounds[1:], strict=True)
    ]
    np.testing.assert_allclose(norms, [1.0, 1.0, 1.0], rtol=1e-4)
    np.testing.assert_allclose(out.mean(0), 0, atol=1e-4)
    assert std.to_dict()["block_names"] == ["state", "env", "camera"]
    assert std.to_dict()["block_dims"] == widths


def test_constant_columns_do_not_give_nan():
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.normal(size=(50, 3)), np.full((50, 2), 7.0)], axis=1)
    out = BlockStandardizer.fit(values, [3, 2]).transform(values)
    assert np.all(np.isfinite(out))
    np.testing.assert_array_equal(out[:, 3:], 0)
    np.testing.assert_allclose((out[:, :3].astype(np.float64) ** 2).sum(1).mean(), 1.0, rtol=1e-4)
    actions = standardize_actions(np.concatenate([rng.normal(size=(50, 1)), np.full((50, 1), -3.0)], 1))
    assert np.all(np.isfinite(actions)) and np.all(actions[:, 1] == 0)


def test_nan_input_raises_naming_the_row():
    values = np.random.default_rng(0).normal(size=(20, 4))
    values[13, 2] = np.nan
    values[17, 0] = np.inf
    with pytest.raises(SBRError, match=r"2 row\(s\), first at row 13"):
        BlockStandardizer.fit(values, [2, 2])
    with pytest.raises(SBRError, match="row 13"):
        check_finite("states", values)
    with pytest.raises(SBRError, match="row 13"):
        standardize_actions(values)
    check_finite("states", values[:13])  # clean rows pass


def test_nan_input_raises_naming_the_episode_and_frame():
    values = np.random.default_rng(0).normal(size=(20, 4))
    values[13, 2] = np.nan
    values[17, 0] = np.inf
    episode_index = np.repeat([4, 7], 10)
    frame_index = np.tile(np.arange(10), 2)
    with pytest.raises(SBRError) as error:
        check_finite("observation.state", values, episode_index=episode_index, frame_index=frame_index)
    assert str(error.value) == (
        "'observation.state' holds NaN or inf in 2 frame(s) of episode(s) [7] (first: episode 7, frame 3). "
        "Remove those episodes with lerobot.datasets.delete_episodes, or fix the recording, before retrieval."
    )
    check_finite("states", values[:13], episode_index[:13], frame_index[:13])
    with pytest.raises(ValueError, match="both"):
        check_finite("states", values[:13], episode_index=episode_index[:13])


def test_standardizer_bad_shapes_raise():
    with pytest.raises(SBRError):
        BlockStandardizer.fit(np.zeros((0, 3)), [3])
    with pytest.raises(SBRError):
        BlockStandardizer.fit(np.zeros((5, 3)), [2, 2])
