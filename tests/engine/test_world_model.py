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
    TrainingLog,
    WorldModelConfig,
    clipped_step,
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
    assert summary["warning"] is None and len(log.grad_norms) == 300
    assert summary["grad_norm_max"] == pytest.approx(max(log.grad_norms), rel=1e-6)


def test_learning_rate_warms_up_then_decays_along_a_cosine():
    config = WorldModelConfig(steps=101, lr=1e-2, warmup_fraction=0.1, min_lr_fraction=0.1)
    lrs = np.array([config.learning_rate(step) for step in range(config.steps)])
    np.testing.assert_allclose(lrs[:10], 1e-2 * np.arange(1, 11) / 10, rtol=1e-9)  # linear warm-up
    assert np.all(np.diff(lrs[10:]) <= 1e-15) and lrs[10] == pytest.approx(1e-2, rel=1e-9)
    assert lrs[-1] == pytest.approx(1e-3, rel=1e-9)  # ends at min_lr_fraction * lr
    midway = 10 + (101 - 10 - 1) // 2  # half-way through the cosine: the mean of peak and floor
    assert lrs[midway] == pytest.approx(0.5 * (1e-2 + 1e-3), rel=1e-9)
    flat = WorldModelConfig(steps=20, lr=3e-3, warmup_fraction=0, min_lr_fraction=1)
    assert [flat.learning_rate(s) for s in range(20)] == pytest.approx([3e-3] * 20, rel=1e-9)


def test_training_uses_the_schedule(system, monkeypatch):
    _, states, actions, ep = system
    seen = []
    step = torch.optim.AdamW.step

    def recording_step(self, *args, **kwargs):
        seen.append(self.param_groups[0]["lr"])
        return step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.AdamW, "step", recording_step)
    config = small_config(steps=40, lr=2e-3, warmup_fraction=0.25, min_lr_fraction=0.05)
    train_world_model(states, actions, ep, config, progress=False)
    np.testing.assert_allclose(seen, [config.learning_rate(s) for s in range(40)], rtol=1e-12)


@pytest.mark.parametrize("clip", [0.5, 0.0])
def test_clipped_step_bounds_the_gradient_norm(clip):
    torch.manual_seed(0)
    model = torch.nn.Linear(6, 3)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.0)  # lr 0: the step leaves the gradients to read
    loss = (model(torch.full((8, 6), 100.0)) ** 2).sum()
    before = clipped_step(model, optimizer, loss, clip)
    after = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in model.parameters()])).item()
    assert before > 100  # the raw gradient is large
    if clip:
        assert after == pytest.approx(clip, rel=1e-4)
    else:
        assert after == pytest.approx(before, rel=1e-5)


def test_loss_curve_holds_the_mean_of_each_block_its_name_says():
    losses = [float(v) for v in np.linspace(10, 1, 1500)]
    summary = TrainingLog(losses=losses, grad_norms=[1.0] * 1500, grad_clip_norm=0.5).to_dict()
    assert summary["loss_curve_block_steps"] == 75
    curve = summary["loss_curve_block_means"]
    assert len(curve) == 20
    np.testing.assert_allclose(curve, np.reshape(losses, (20, 75)).mean(axis=1), rtol=1e-9)
    assert summary["loss_last_mean"] == pytest.approx(curve[-1]) and summary["clipped_steps"] == 1500
    short = TrainingLog(losses=[3.0, 2.0, 1.0]).to_dict()  # fewer steps than points: one step per block
    assert short["loss_curve_block_steps"] == 1 and short["loss_curve_block_means"] == [3.0, 2.0, 1.0]


def test_a_final_loss_far_above_its_best_warns(caplog):
    falling = list(np.linspace(5, 1, 100))
    assert TrainingLog(losses=falling).instability_warning() is None
    climbed = falling[:50] + [4.0] * 50  # best block 1st half ~3, last ~4: not 2x
    assert TrainingLog(losses=climbed).instability_warning() is None
    spiked = falling + [12.9] * 100  # ends at 12.9 against a best of about 1
    message = TrainingLog(losses=spiked).instability_warning()
    assert message is not None and "12.9" in message and "lower learning rate (lr)" in message
    assert TrainingLog(losses=spiked).to_dict()["warning"] == message


def test_training_whose_loss_climbs_logs_the_warning(system, caplog, monkeypatch):
    _, states, actions, ep = system
    calls = []
    loss = WorldModel.loss

    def climbing_loss(self, *args, **kwargs):  # the loss as a run that blows up half-way would see it
        value, parts = loss(self, *args, **kwargs)
        calls.append(1)
        return value * (1.0 if len(calls) <= 100 else 50.0), parts

    monkeypatch.setattr(WorldModel, "loss", climbing_loss)
    with caplog.at_level("WARNING", logger="lerobot_sbr.engine.world_model_training"):
        _, log = train_world_model(states, actions, ep, small_config(steps=200), progress=False)
    assert log.to_dict()["warning"] is not None
    assert any("World-model training ended at loss" in r.getMessage() for r in caplog.records)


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
