"""The ``act_sbr`` policy (LeRobot's ACT, SBR-weighted behaviour cloning).

Only the configuration is imported eagerly (it registers ``--policy.type=act_sbr``); the policy class and
the processor factory load on first access.
"""

from __future__ import annotations

import importlib
from typing import Any

from .configuration_act_sbr import ActSbrConfig

_LAZY = {
    "ActSbrPolicy": "modeling_act_sbr",
    "make_act_sbr_pre_post_processors": "processor_act_sbr",
}

__all__ = ["ActSbrConfig", "ActSbrPolicy", "make_act_sbr_pre_post_processors"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
