"""The context frames an output needs for the policy it will train: read from that policy's own config.

A policy trained by ``lerobot-train`` sees, for each frame, an observation history and an action chunk
(LeRobot's ``delta_timestamps``, from the config's ``observation_delta_indices`` and
``action_delta_indices``). A retrieved segment is padded with weight-0 context frames so that the history
before its first frame and the chunk after its last one are real frames rather than padding
(``action_is_pad``): ``context_before`` reaches the oldest offset, ``context_after`` the furthest action.

With their defaults: ``baku_sbr`` 0 before / 9 after (chunk 10), ``act_sbr`` 0 / 99 (chunk 100),
``diffusion_sbr`` 1 / 62 (2 observation steps, horizon 64).
"""

from __future__ import annotations

import importlib
from functools import cache

# The policy types an output can be fitted to -> the module and class of their config.
POLICY_CONFIGS = {
    "baku_sbr": ("lerobot_sbr.policies.baku_sbr.configuration_baku_sbr", "BakuSbrConfig"),
    "act_sbr": ("lerobot_sbr.policies.act_sbr.configuration_act_sbr", "ActSbrConfig"),
    "diffusion_sbr": ("lerobot_sbr.policies.diffusion_sbr.configuration_diffusion_sbr", "DiffusionSbrConfig"),
}
# The type the Next: command names for an output without context frames (``for_unweighted_policy``, made
# for policies that ignore sbr.weight): LeRobot's own ACT or Diffusion Policy (ACT for the default).
UNWEIGHTED_TYPES = {"baku_sbr": "act", "act_sbr": "act", "diffusion_sbr": "diffusion"}


def context_from_indices(observation: list[int] | None, action: list[int] | None) -> tuple[int, int]:
    """``(context_before, context_after)`` that cover a policy's delta indices (frame offsets).

    Args:
        observation: The policy's ``observation_delta_indices`` (None: the current frame only).
        action: Its ``action_delta_indices`` (None: the current action only).
    """
    offsets = [0, *(observation or []), *(action or [])]
    return max(0, -min(offsets)), max(0, max(offsets))


@cache
def policy_context(policy: str) -> tuple[int, int]:
    """``(context_before, context_after)`` for ``policy`` with its config's defaults.

    Args:
        policy: One of :data:`POLICY_CONFIGS`.
    """
    module, name = POLICY_CONFIGS[policy]
    config = getattr(importlib.import_module(module), name)(device="cpu")
    return context_from_indices(config.observation_delta_indices, config.action_delta_indices)


def policy_shape(policy: str) -> str:
    """What of ``policy``'s defaults sets the context, in words (``action chunk 100``)."""
    module, name = POLICY_CONFIGS[policy]
    config = getattr(importlib.import_module(module), name)(device="cpu")
    if hasattr(config, "horizon"):
        return f"{config.n_obs_steps} observation steps, horizon {config.horizon}"
    history = f"observation history {config.n_obs_steps}, " if config.n_obs_steps > 1 else ""
    return f"{history}action chunk {config.chunk_size}"
