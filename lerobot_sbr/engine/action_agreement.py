"""Down-weighting retrieved frames whose actions disagree with the experts' (``action_agreement``).

A departure from the paper: state retrieval cannot see action quality, so a retrieved frame on the expert
path whose recorded action is noise keeps its γ^k weight. Here a ridge regression from states to actions is
fitted on the expert frames, and each frame's weight is multiplied by exp(-e / (2 σ²)), e its squared
action residual under that fit and σ² the experts' own mean squared residual: a frame that acts like the
experts keeps most of its weight, one whose action is far off loses it.
"""

from __future__ import annotations

import numpy as np

from lerobot_sbr.engine.delta_selection import weighted_ridge
from lerobot_sbr.errors import ParameterError


def action_agreement(
    expert_states: np.ndarray,
    expert_actions: np.ndarray,
    states: np.ndarray,
    actions: np.ndarray,
    ridge: float = 1e-2,
) -> np.ndarray:
    """The weight factor in [0, 1] of each frame of ``states``/``actions`` (standardised, like the experts).

    Args:
        expert_states: Expert frames' states, (N_e, D).
        expert_actions: Their actions, (N_e, A).
        states: States of the frames to weigh, (N, D).
        actions: Their actions, (N, A).
        ridge: L2 penalty of the fit.

    Raises:
        ParameterError: For ``action_agreement`` (the command layer names its flag): fewer expert frames than
            state dimensions + 1 (the fit is undetermined).
    """
    if len(expert_states) <= expert_states.shape[1]:
        raise ParameterError(
            "action_agreement",
            f"fits actions on {expert_states.shape[1]} state dimensions but has only "
            f"{len(expert_states)} expert frames; select more experts or turn it off.",
        )
    coef = weighted_ridge(expert_states, expert_actions, np.ones(len(expert_states)), ridge)

    def squared_residual(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        prediction = np.concatenate([x, np.ones((len(x), 1))], axis=1) @ coef
        return ((prediction - y) ** 2).sum(axis=1)

    scale = max(float(squared_residual(expert_states, expert_actions).mean()), np.finfo(np.float64).tiny)
    return np.exp(-0.5 * squared_residual(states, actions) / scale).astype(np.float32)
