"""The action-agreement factor: frames acting like the experts keep their weight, others lose it."""

import numpy as np
import pytest

from lerobot_sbr.engine.action_agreement import action_agreement
from lerobot_sbr.errors import ParameterError


def _policy(states: np.ndarray) -> np.ndarray:
    return np.stack([states[:, 0] - states[:, 1], 0.5 * states[:, 2]], axis=1)


def test_agreeing_frames_keep_their_weight_and_noisy_ones_lose_it():
    rng = np.random.default_rng(0)
    expert = rng.normal(size=(400, 3))
    expert_actions = _policy(expert) + 0.05 * rng.normal(size=(400, 2))
    states = rng.normal(size=(200, 3))
    good = _policy(states[:100]) + 0.05 * rng.normal(size=(100, 2))
    noisy = _policy(states[100:]) + rng.normal(size=(100, 2))
    factor = action_agreement(expert, expert_actions, states, np.concatenate([good, noisy]))
    assert factor.dtype == np.float32 and ((factor >= 0) & (factor <= 1)).all()
    assert np.median(factor[:100]) > 0.5 and np.median(factor[100:]) < 0.01
    assert factor[:100].mean() > 10 * factor[100:].mean()


def test_scale_free():
    """Scaling the actions by any factor changes nothing (σ² is measured on the experts)."""
    rng = np.random.default_rng(1)
    expert, states = rng.normal(size=(100, 3)), rng.normal(size=(50, 3))
    expert_actions = _policy(expert) + 0.1 * rng.normal(size=(100, 2))
    actions = _policy(states) + 0.3 * rng.normal(size=(50, 2))
    base = action_agreement(expert, expert_actions, states, actions, ridge=1e-6)
    scaled = action_agreement(expert, 1e3 * expert_actions, states, 1e3 * actions, ridge=1e-6)
    np.testing.assert_allclose(base, scaled, rtol=1e-4, atol=1e-6)


def test_too_few_experts():
    with pytest.raises(ParameterError, match="3 state dimensions but has only 3 expert frames") as error:
        action_agreement(np.zeros((3, 3)), np.zeros((3, 2)), np.zeros((1, 3)), np.zeros((1, 2)))
    assert error.value.parameter == "action_agreement"  # the command layer names its flag
