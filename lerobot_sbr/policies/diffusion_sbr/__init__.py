"""The ``diffusion_sbr`` policy (LeRobot's Diffusion Policy, SBR-weighted behaviour cloning).

Only the configuration is imported eagerly (it registers ``--policy.type=diffusion_sbr``); the policy class
and the processor factory load on first access.
"""

from __future__ import annotations

import importlib
from typing import Any

from .configuration_diffusion_sbr import DiffusionSbrConfig

_LAZY = {
    "DiffusionSbrPolicy": "modeling_diffusion_sbr",
    "make_diffusion_sbr_pre_post_processors": "processor_diffusion_sbr",
}

__all__ = ["DiffusionSbrConfig", "DiffusionSbrPolicy", "make_diffusion_sbr_pre_post_processors"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
