"""The world-model cache: a second embedding of the same inputs and settings trains nothing."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import FAST_ARGS, MAIN_DELTA, run_cli

from lerobot_sbr.engine.world_model_training import WorldModelConfig
from lerobot_sbr.retrieve import world_model_cache
from lerobot_sbr.retrieve.world_model_cache import EmbeddingRequest, cached_embed, world_model_cache_dir


def _inputs(seed: int = 0):
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(120, 5)).astype(np.float32)
    actions = rng.normal(size=(120, 2)).astype(np.float32)
    return states, actions, np.repeat(np.arange(6), 20)


def _config(**overrides) -> WorldModelConfig:
    return WorldModelConfig(**{"latent_dim": 4, "hidden_dim": 16, "steps": 12, "batch_size": 16, **overrides})


def _embed(cache_dir, states, actions, episodes, config=None, mode="world_model", images=None):
    request = EmbeddingRequest(states, actions, episodes, mode, config or _config(), "cpu", images)
    return cached_embed(request, cache_dir)


@pytest.fixture
def no_training(monkeypatch):
    """Makes any training fail: what runs with it must come from the cache."""

    def refuse(*args, **kwargs):
        raise AssertionError("the world model was trained again")

    monkeypatch.setattr(world_model_cache, "embed", refuse)


def test_a_second_embedding_comes_from_the_cache(tmp_path, monkeypatch):
    states, actions, episodes = _inputs()
    first, log, hit = _embed(tmp_path, states, actions, episodes)
    assert not hit and not log.cached and len(log.losses) == 12
    monkeypatch.setattr(world_model_cache, "embed", lambda *a, **k: pytest.fail("trained again"))
    second, cached_log, hit = _embed(tmp_path, states, actions, episodes)
    assert hit and cached_log.cached
    np.testing.assert_array_equal(first, second)
    assert cached_log.losses == log.losses and cached_log.grad_norms == log.grad_norms
    assert cached_log.to_dict()["cached"] is True
    assert list((tmp_path / "world_models").glob("*.npy"))  # under --cache-dir, in its own folder


@pytest.mark.parametrize("change", ["state", "action", "episodes", "seed", "steps", "mode", "images"])
def test_other_inputs_or_settings_train_again(tmp_path, change):
    states, actions, episodes = _inputs()
    _embed(tmp_path, states, actions, episodes)
    config, mode, images = _config(), "world_model", None
    if change == "state":
        states = states.copy()
        states[37, 2] += 1e-3
    elif change == "action":
        actions = actions.copy()
        actions[5, 0] = -actions[5, 0]
    elif change == "episodes":
        episodes = np.repeat(np.arange(4), 30)
    elif change == "seed":
        config = _config(seed=1)
    elif change == "steps":
        config = _config(steps=13)
    elif change == "mode":
        mode = "autoencoder"
    else:
        images = np.zeros((120, 1, 3, 8, 8), dtype=np.uint8)
    _, log, hit = _embed(tmp_path, states, actions, episodes, config, mode, images)
    assert not hit and not log.cached


def test_a_corrupt_entry_is_trained_again(tmp_path):
    states, actions, episodes = _inputs()
    first, _, _ = _embed(tmp_path, states, actions, episodes)
    for path in (tmp_path / "world_models").glob("*.npy"):
        path.write_bytes(path.read_bytes()[:-8])
    second, log, hit = _embed(tmp_path, states, actions, episodes)
    assert not hit
    np.testing.assert_array_equal(first, second)  # same seed: training again gives the same embedding
    _, _, hit = _embed(tmp_path, states, actions, episodes)
    assert hit  # and the rewritten entry serves the next run


def test_encoder_none_is_not_cached(tmp_path):
    states, actions, episodes = _inputs()
    latents, log, hit = _embed(tmp_path, states, actions, episodes, mode="none")
    assert log is None and not hit and not (tmp_path / "world_models").exists()
    np.testing.assert_array_equal(latents, states)


def test_default_folder_is_beside_the_feature_cache(private_world_model_cache):
    assert world_model_cache_dir(None) == private_world_model_cache
    assert world_model_cache_dir("/x/cache").as_posix() == "/x/cache/world_models"


@pytest.mark.slow
def test_dry_run_after_a_run_trains_nothing(toy_video, main_run, camera_args, no_training):
    """A δ sweep after the main run (same inputs, scratch camera frames) uses the cached world model."""
    args = ["retrieve", *toy_video.args(), "--expert-episodes", "0-2", *FAST_ARGS, *camera_args]
    result = run_cli([*args, "--dry-run", "--delta", str(MAIN_DELTA), "0.95", "0.98", "0.99"])
    assert result.rc == 0, result.err
    assert main_run.report["world_model_training"]["cached"] is False
    rows = {float(line.split()[0]): line.split(maxsplit=5)[5] for line in result.out.splitlines()[2:6]}
    assert sorted(rows) == [MAIN_DELTA, 0.95, 0.98, 0.99]
    expected = main_run.report["search"][str(MAIN_DELTA)]["retrieved_per_step"]
    assert json.loads(rows[MAIN_DELTA]) == expected  # the same latents as the run's
