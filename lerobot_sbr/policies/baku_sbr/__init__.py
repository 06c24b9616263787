"""The ``baku_sbr`` policy (BAKU-like transformer, SBR-weighted behaviour cloning).

Only the configuration is imported eagerly (it registers ``--policy.type=baku_sbr``); the policy class and
the processor factory load on first access.
"""

from __future__ import annotations

import importlib
from typing import Any

from .configuration_baku_sbr import BakuSbrConfig

_LAZY = {
    "BakuSbrPolicy": "modeling_baku_sbr",
    "make_baku_sbr_pre_post_processors": "processor_baku_sbr",
}

__all__ = ["BakuSbrConfig", "BakuSbrPolicy", "make_baku_sbr_pre_post_processors"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
