"""What the benchmark scripts share: environment defaults, the CPU name, a stopwatch, markdown table rows,
the runner of jobs side by side.

Standard library only, so that a script can set the environment with it before numpy or torch is imported.
"""

from __future__ import annotations

import logging
import os
import platform
import time
from collections.abc import Callable, Iterable, MutableMapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from threading import Lock
from typing import Any

logger = logging.getLogger(__name__)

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


def run_parallel(
    jobs: Sequence[tuple],
    run: Callable[..., Any],
    n_parallel: int,
    on_done: Callable[[list[Any]], None] = lambda results: None,
) -> tuple[list[Any], list[str]]:
    """Runs ``run(*job)`` for every job, ``n_parallel`` at a time (threads; each run starts subprocesses).

    Args:
        jobs: The arguments of each run.
        run: One run; a ``RuntimeError`` (a failed command) is recorded and the others go on.
        n_parallel: Runs side by side.
        on_done: Called with the finished results (in job order) after each run, one call at a time.

    Returns:
        The results in job order (failed runs left out) and the failure messages (``"<job>: <error>"``).
    """
    done: dict[int, Any] = {}
    failures: list[str] = []
    lock = Lock()

    def one(i: int) -> None:
        try:
            result = run(*jobs[i])
        except RuntimeError as e:
            logger.error("run %s failed: %s", jobs[i], e)
            with lock:
                failures.append(f"{jobs[i]}: {e}")
            return
        with lock:
            done[i] = result
            on_done([done[k] for k in sorted(done)])

    with ThreadPoolExecutor(max_workers=max(1, n_parallel)) as pool:
        list(pool.map(one, range(len(jobs))))
    return [done[k] for k in sorted(done)], failures
