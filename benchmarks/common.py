"""What the benchmark scripts share: environment defaults, the CPU name, a stopwatch, markdown table rows.

Standard library only, so that a script can set the environment with it before numpy or torch is imported.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Iterable, MutableMapping

# Offline, one thread per process (the machines are shared), quiet AV1 encoder, headless MuJoCo.
ENV_DEFAULTS = {"HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "SVT_LOG": "1", "MUJOCO_GL": "egl"}


def set_env_defaults(env: MutableMapping[str, str] = os.environ, **extra: str) -> MutableMapping[str, str]:
    """Sets :data:`ENV_DEFAULTS` and ``extra`` in ``env`` where they are not set already; returns ``env``.

    Args:
        env: The environment to complete (default: this process's, before numpy or torch is imported).
        **extra: More variables to default, e.g. ``WANDB_MODE="disabled"``.
    """
    for name, value in {**ENV_DEFAULTS, **extra}.items():
        env.setdefault(name, value)
    return env


def cpu_name() -> str:
    """The processor as Python's ``platform`` names it (the machine type where it does not)."""
    return platform.processor() or platform.machine()


class Stopwatch:
    """Wall time (``time.perf_counter``) of a ``with`` block: ``seconds``, set when the block ends."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._start = 0.0

    def __enter__(self) -> Stopwatch:
        self._start = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.seconds = time.perf_counter() - self._start


def markdown_row(cells: Iterable[str]) -> str:
    """``| a | b | c |``."""
    return "| " + " | ".join(cells) + " |"


def markdown_rule(n_columns: int) -> str:
    """The header rule of a markdown table of ``n_columns`` left-aligned columns: ``|---|---|``."""
    return "|---" * n_columns + "|"
