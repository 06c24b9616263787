"""Scaling benchmark of the backward search: time and peak memory against one exact nearest-expert pass.

For every (|D_o|, |D_e|) pair of the grid a fresh worker process generates synthetic latent trajectories
(latent dim 32), times one exact nearest-expert pass (``nearest_distances(z_o, z_e)`` alone), then runs
:func:`lerobot_sbr.engine.search.backward_search` for each K. The script prints one markdown table with, per
configuration, the frames retrieved, the search time, the ratio search / one pass next to the ratio the cost
model predicts (the search computes |D_o| x (|D_e| + |D_u|) distances, so 1 + |D_u| / |D_e|), and the peak
resident-set growth of each call next to the largest distance block (query_chunk x reference_chunk floats)
and the input size. Targets (method.md, "Backward search"): K = 10 costs at most 1.3x one pass, and peak
memory is bounded by the block size (it must not grow with |D_o| x |D_e|).

Synthetic data: an 8-d task state is embedded into 32-d latents (linear map, a mild sinusoidal
nonlinearity, small isotropic noise). Expert episodes walk from a small start region straight to a goal;
imperfect episodes start from a wider region, detour through a random waypoint and then end either at the
goal (a fifth of them) or at a random end point. Every path carries random-walk noise; episodes have
100-200 frames. So some imperfect episodes join the expert "tube" part-way and the search, at δ = 0.95,
retrieves the frames leading into it (about 0.1-0.2 % of |D_o| at K = 1 and 8-13 % at K = 10).

Peak memory: before each measured call the worker resets the kernel's peak-RSS mark (``echo 5 >
/proc/self/clear_refs``, Linux >= 4.0) and reads ``VmHWM`` after it, so the growth covers torch's
allocations that tracemalloc cannot see. Where the reset is unavailable a thread samples ``/proc/self/statm``
every 0.5 ms instead. On CUDA the device's peak allocation is reported as well.

Run (from the repository root)::

    .venv/bin/python benchmarks/search_scaling.py --quick
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/search_scaling.py --threads 1 \\
        --sizes 10k 100k 1M --experts 5k 50k --k 1 10

Configurations with |D_o| x |D_e| above ``--max-pairs`` are listed as skipped instead of run.

Backends: ``--backend exact faiss`` times :func:`backward_search` with each backend instead (no one-pass
column) and prints, per (|D_o|, |D_e|, K, backend), the seconds, the speed-up over exact, the Jaccard index
of the retrieved set against exact's, the sampled agreement of the faiss distances and the peak RSS of the
worker during the call. ``--dim`` sets the latent dimension; ``--reference-cache DIR`` keeps each exact
result and reuses it, so a faiss-only rerun still reports speed-up and Jaccard::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/search_scaling.py --threads 1 --sizes 100k 1M \\
        --experts 50k --k 10 --dim 64 --backend exact faiss --reference-cache /tmp/sbr_cache --max-pairs 1e12
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import platform
import re
import resource
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from benchmarks.common import Stopwatch, markdown_row  # noqa: E402

LATENT_DIM = 32
TASK_DIM = 8
WORKER_MARKER = "@@SEARCH_SCALING_RESULT@@"
QUICK_GRID = {"sizes": [5_000, 20_000], "experts": [1_000, 4_000], "k": [1, 10]}
FULL_GRID = {"sizes": [10_000, 100_000, 1_000_000], "experts": [5_000, 50_000], "k": [1, 10]}
MIB = 1024**2
GENERATE_CHUNK = 2_000_000
"""Frames generated at once (whole episodes); bounds the float64 temporaries of a large |D_o|."""


# --------------------------------------------------------------------------------------------------------
# Synthetic data
# --------------------------------------------------------------------------------------------------------


@dataclass
class SyntheticLatents:
    """Expert and imperfect latent trajectories.

    Attributes:
        expert: Expert latents, shape (N_e, dim), float32.
        imperfect: Imperfect latents, shape (N_o, dim), float32, each episode contiguous and in time order.
        imperfect_episode_index: Episode of each imperfect frame, shape (N_o,).
    """

    expert: np.ndarray
    imperfect: np.ndarray
    imperfect_episode_index: np.ndarray


def episode_lengths(n_frames: int, rng: np.random.Generator, low: int = 100, high: int = 200) -> np.ndarray:
    """Episode lengths drawn uniformly in [low, high] that sum to exactly ``n_frames``.

    Args:
        n_frames: Total number of frames, >= 1.
        rng: Random generator.
        low: Shortest episode.
        high: Longest episode.

    Returns:
        Integer lengths; the last one is trimmed (or merged into the previous one when it would be shorter
        than ``low // 2``) so that they sum to ``n_frames``.
    """
    lengths = rng.integers(low, high + 1, size=n_frames // low + 1)
    ends = np.cumsum(lengths)
    n_episodes = int(np.searchsorted(ends, n_frames)) + 1
    lengths = lengths[:n_episodes].copy()
    lengths[-1] -= int(lengths.sum()) - n_frames
    if len(lengths) > 1 and lengths[-1] < low // 2:
        lengths[-2] += lengths[-1]
        lengths = lengths[:-1]
    return lengths


def _walk_through(
    waypoints: np.ndarray, lengths: np.ndarray, step_std: float, rng: np.random.Generator
) -> np.ndarray:
    """Task states of episodes that walk start -> waypoint -> end with random-walk noise.

    Args:
        waypoints: Shape (n_episodes, 3, task_dim): start, waypoint and end of each episode.
        lengths: Frames per episode.
        step_std: Standard deviation of the random-walk increment per frame and dimension.
        rng: Random generator.

    Returns:
        Shape (sum(lengths), task_dim) float64 task states.
    """
    steps = rng.normal(0.0, step_std, size=(int(lengths.sum()), waypoints.shape[2]))
    ends = np.cumsum(lengths)
    first = 0
    while first < len(lengths):
        offset = int(ends[first - 1]) if first else 0
        last = max(first + 1, int(np.searchsorted(ends, offset + GENERATE_CHUNK, side="right")))
        rows = slice(offset, int(ends[last - 1]))
        steps[rows] = _walk_segment(waypoints[first:last], lengths[first:last], steps[rows])
        first = last
    return steps


def _walk_segment(waypoints: np.ndarray, lengths: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """:func:`_walk_through` for a run of whole episodes, given their random-walk increments ``steps``."""
    episode = np.repeat(np.arange(len(lengths)), lengths)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    t = np.arange(len(episode)) - starts[episode]
    u = (t / np.maximum(lengths[episode] - 1, 1))[:, None]
    p0, p1, p2 = waypoints[episode, 0], waypoints[episode, 1], waypoints[episode, 2]
    first_half = u < 0.5
    path = np.where(first_half, p0 + (p1 - p0) * (2 * u), p1 + (p2 - p1) * (2 * u - 1))
    steps[starts] = 0.0
    walk = np.cumsum(steps, axis=0)
    walk -= walk[starts][episode]
    return path + walk


def make_latents(
    n_imperfect: int,
    n_expert: int,
    seed: int = 0,
    task_dim: int = TASK_DIM,
    goal_fraction: float = 0.2,
    detour_std: float = 2.5,
    latent_dim: int = LATENT_DIM,
) -> SyntheticLatents:
    """Synthetic expert and imperfect latent trajectories (see the module docstring).

    The embedding and the goal depend on ``seed`` only, the expert frames on (``seed``, ``n_expert``) and the
    imperfect frames on (``seed``, ``n_imperfect``), so a given |D_o| sees the same data for every |D_e|.

    Args:
        n_imperfect: |D_o|, imperfect frames.
        n_expert: |D_e|, expert frames.
        seed: Seed of the generators.
        task_dim: Dimension of the task state that the latents embed.
        goal_fraction: Fraction of the imperfect episodes that end at the expert goal.
        detour_std: Spread of the imperfect episodes' waypoints and (failed) end points.
        latent_dim: Dimension of the latents.

    Returns:
        The latents and the imperfect episode index.
    """
    rng = np.random.default_rng([seed, 0])
    goal = rng.normal(size=task_dim)
    goal *= 4.0 / np.linalg.norm(goal)
    linear = rng.normal(size=(task_dim, latent_dim)) / np.sqrt(task_dim)
    warp = rng.normal(size=(task_dim, latent_dim))

    def embed(states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        z = np.empty((len(states), latent_dim), dtype=np.float32)
        for start in range(0, len(states), GENERATE_CHUNK):
            part = states[start : start + GENERATE_CHUNK]
            z[start : start + len(part)] = part @ linear + 0.5 * np.sin(part @ warp)
        for start in range(0, len(states), GENERATE_CHUNK):
            block = z[start : start + GENERATE_CHUNK]
            block += rng.normal(0.0, 0.02, size=block.shape).astype(np.float32)
        return z

    rng = np.random.default_rng([seed, 1])
    lengths = episode_lengths(n_expert, rng)
    start = rng.normal(0.0, 0.5, size=(len(lengths), task_dim))
    end = goal + rng.normal(0.0, 0.2, size=start.shape)
    expert = embed(_walk_through(np.stack([start, (start + end) / 2, end], axis=1), lengths, 0.02, rng), rng)

    rng = np.random.default_rng([seed, 2])
    lengths = episode_lengths(n_imperfect, rng)
    n = len(lengths)
    start = rng.normal(0.0, 1.0, size=(n, task_dim))
    detour = rng.normal(0.0, detour_std, size=(n, task_dim))
    reaches_goal = rng.random(n) < goal_fraction
    end = np.where(
        reaches_goal[:, None],
        goal + rng.normal(0.0, 0.2, size=(n, task_dim)),
        rng.normal(0.0, detour_std, size=(n, task_dim)),
    )
    imperfect = embed(_walk_through(np.stack([start, detour, end], axis=1), lengths, 0.03, rng), rng)
    return SyntheticLatents(expert, imperfect, np.repeat(np.arange(n), lengths))


# --------------------------------------------------------------------------------------------------------
# Peak memory
# --------------------------------------------------------------------------------------------------------


def current_rss() -> int:
    """Resident set size of this process in bytes (``/proc/self/statm``)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _rss_high_water_mark() -> int:
    """Peak resident set size (``VmHWM``) in bytes."""
    with open("/proc/self/status") as f:
        match = re.search(r"^VmHWM:\s+(\d+)\s+kB", f.read(), flags=re.MULTILINE)
    if match is None:
        raise OSError("VmHWM missing from /proc/self/status")
    return int(match.group(1)) * 1024


def _reset_high_water_mark() -> bool:
    """Resets the kernel's peak-RSS mark to the current RSS; False where that is not supported."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return _rss_high_water_mark() <= current_rss() + 16 * MIB
    except OSError:
        return False


def memory_method() -> str:
    """How :class:`PeakMemory` measures on this machine, in words."""
    if _reset_high_water_mark():
        return "VmHWM after resetting it (/proc/self/clear_refs = 5)"
    return "/proc/self/statm sampled every 0.5 ms, and ru_maxrss"


class PeakMemory:
    """Context manager measuring the peak RSS growth (and peak CUDA allocation) of the enclosed code.

    Attributes:
        rss_growth: Peak RSS during the block minus the RSS at its start, in bytes.
        peak_rss: Peak RSS of the process during the block, in bytes.
        cuda_peak: Peak CUDA allocation minus the allocation at the start, in bytes (0 off CUDA).
    """

    def __init__(self, device: str = "cpu") -> None:
        """Prepares the measurement.

        Args:
            device: Torch device of the measured code; CUDA peaks are read when it is a CUDA device.
        """
        self.device = device
        self.rss_growth = 0
        self.peak_rss = 0
        self.cuda_peak = 0
        self._start = 0
        self._cuda_start = 0
        self._use_hwm = False
        self._sampled_peak = 0
        self._maxrss_start = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _sample(self) -> None:
        while not self._stop.is_set():
            self._sampled_peak = max(self._sampled_peak, current_rss())
            time.sleep(0.0005)

    def __enter__(self) -> PeakMemory:
        if self.device.startswith("cuda"):
            import torch

            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            self._cuda_start = torch.cuda.memory_allocated(self.device)
        self._use_hwm = _reset_high_water_mark()
        self._start = current_rss()
        if not self._use_hwm:
            self._maxrss_start = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
            self._sampled_peak = self._start
            self._stop.clear()
            self._thread = threading.Thread(target=self._sample, daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.device.startswith("cuda"):
            import torch

            torch.cuda.synchronize(self.device)
            self.cuda_peak = torch.cuda.max_memory_allocated(self.device) - self._cuda_start
        if self._use_hwm:
            peak = _rss_high_water_mark()
        else:
            self._stop.set()
            assert self._thread is not None
            self._thread.join()
            peak = max(self._sampled_peak, current_rss())
            maxrss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
            if maxrss > self._maxrss_start:
                peak = max(peak, maxrss)
        self.rss_growth = max(0, peak - self._start)
        self.peak_rss = peak


# --------------------------------------------------------------------------------------------------------
# Worker: one (|D_o|, |D_e|) pair in a fresh process
# --------------------------------------------------------------------------------------------------------


@dataclass
class WorkerSpec:
    """One (|D_o|, |D_e|) pair and the settings shared by all its measurements."""

    n_imperfect: int
    n_expert: int
    ks: list[int]
    threads: int
    device: str
    query_chunk: int
    reference_chunk: int
    dtype: str
    delta: float
    gamma: float
    mode: str
    seed: int
    min_time: float
    dim: int = LATENT_DIM
    backends: list[str] = field(default_factory=lambda: ["exact"])
    faiss_index: str = "auto"
    faiss_nprobe: int = 16
    reference_cache: str | None = None


@dataclass
class Measurement:
    """Time (best of the repeats) and peak memory of one measured call."""

    seconds: float
    repeats: int
    rss_growth: int
    cuda_peak: int
    extra: dict[str, Any] = field(default_factory=dict)
    peak_rss: int = 0


def release_free_memory() -> None:
    """Collects garbage and returns freed heap pages to the OS, so that RSS growth starts from live data."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def measure(fn: Callable[[], Any], device: str, min_time: float) -> tuple[Measurement, Any]:
    """Runs ``fn`` once, or repeatedly (at most 5 times) until ``min_time`` seconds have been spent.

    Args:
        fn: The call to measure.
        device: Torch device ``fn`` computes on (CUDA is synchronised before reading the clock).
        min_time: Repeat while the total time is below this; the best time is reported.

    Returns:
        The measurement (peak memory over all repeats) and ``fn``'s last return value.
    """
    import torch

    def sync() -> None:
        if device.startswith("cuda"):
            torch.cuda.synchronize(device)

    times: list[float] = []
    result = None
    release_free_memory()
    with PeakMemory(device) as memory:
        while not times or (sum(times) < min_time and len(times) < 5):
            result = None
            sync()
            t0 = time.perf_counter()
            result = fn()
            sync()
            times.append(time.perf_counter() - t0)
    measured = Measurement(min(times), len(times), memory.rss_growth, memory.cuda_peak)
    measured.peak_rss = memory.peak_rss
    return measured, result


def run_worker(spec: WorkerSpec, emit: Callable[[str, dict[str, Any]], None]) -> None:
    """Generates the data, times one exact nearest-expert pass, then the search for each K.

    Each result is handed to ``emit`` as soon as it is measured, so a worker stopped by the time limit still
    reports the measurements it finished.

    Args:
        spec: The pair and its settings.
        emit: Called with ``("info", ...)``, ``("one_pass", ...)`` and ``("k=<K>", ...)``, each carrying a
            JSON-serialisable dict.
    """
    import torch

    from lerobot_sbr.engine.search import SearchConfig, backward_search, nearest_distances

    torch.set_num_threads(spec.threads)
    if spec.backends != ["exact"]:
        run_backend_worker(spec, emit)
        return
    with Stopwatch() as generate:
        data = make_latents(spec.n_imperfect, spec.n_expert, spec.seed, latent_dim=spec.dim)
    dtype = getattr(torch, spec.dtype)
    z_o = torch.as_tensor(data.imperfect, dtype=dtype, device=spec.device)
    z_e = torch.as_tensor(data.expert, dtype=dtype, device=spec.device)
    element = z_o.element_size()
    emit(
        "info",
        {
            "generate_seconds": generate.seconds,
            "input_bytes": (z_o.numel() + z_e.numel()) * element,
            "block_bytes": min(spec.query_chunk, spec.n_imperfect)
            * min(spec.reference_chunk, spec.n_expert)
            * element,
            "n_episodes": int(data.imperfect_episode_index[-1]) + 1,
        },
    )

    # Warm-up (thread pools, kernels) on a tiny problem, outside the measurements.
    nearest_distances(z_o[:256], z_e[:256], spec.query_chunk, spec.reference_chunk)
    warm = SearchConfig(
        k=2,
        query_chunk=spec.query_chunk,
        reference_chunk=spec.reference_chunk,
        device=spec.device,
        dtype=spec.dtype,
    )
    backward_search(data.expert[:200], data.imperfect[:2000], data.imperfect_episode_index[:2000], warm)

    one_pass, _ = measure(
        lambda: nearest_distances(z_o, z_e, spec.query_chunk, spec.reference_chunk),
        spec.device,
        spec.min_time,
    )
    emit("one_pass", asdict(one_pass))
    for k in spec.ks:
        m, result = timed_search(data, search_config(spec, k), spec)
        m.extra = {
            "retrieved": result.num_retrieved,
            "expert_like": int(result.expert_like.sum()),
            "counts": [int(c) for c in result.counts],
            "radius": result.radius,
            "phase_seconds": result.seconds,
        }
        del result
        emit(f"k={k}", asdict(m))


def timed_search(data, config, spec: WorkerSpec):
    """:func:`measure` of one :func:`backward_search` over ``data`` with ``config``: (measurement, result)."""
    from lerobot_sbr.engine.search import backward_search

    return measure(
        lambda: backward_search(data.expert, data.imperfect, data.imperfect_episode_index, config),
        spec.device,
        spec.min_time,
    )


def search_config(spec: WorkerSpec, k: int, backend: str = "exact"):
    """The worker's :class:`SearchConfig` for K = ``k`` and ``backend``."""
    from lerobot_sbr.engine.search import SearchConfig

    return SearchConfig(
        delta=spec.delta,
        k=k,
        gamma=spec.gamma,
        mode=spec.mode,  # type: ignore[arg-type]
        query_chunk=spec.query_chunk,
        reference_chunk=spec.reference_chunk,
        device=spec.device,
        dtype=spec.dtype,
        backend=backend,  # type: ignore[arg-type]
        faiss_index=spec.faiss_index,  # type: ignore[arg-type]
        faiss_nprobe=spec.faiss_nprobe,
    )


def run_backend_worker(spec: WorkerSpec, emit: Callable[[str, dict[str, Any]], None]) -> None:
    """``--backend``: times :func:`backward_search` with each backend for each K and compares retrieved sets.

    The exact backend's retrieved set (run in the same worker, or read from ``--reference-cache``) is the
    reference of the Jaccard index. Emits ``("info", ...)`` and ``("k=<K>/<backend>", ...)``.
    """
    from lerobot_sbr.engine.search import SearchConfig, backward_search

    with Stopwatch() as generate:
        data = make_latents(spec.n_imperfect, spec.n_expert, spec.seed, latent_dim=spec.dim)
    emit(
        "info",
        {
            "generate_seconds": generate.seconds,
            "input_bytes": data.imperfect.nbytes + data.expert.nbytes,
            "n_episodes": int(data.imperfect_episode_index[-1]) + 1,
        },
    )

    def config(backend: str, k: int) -> SearchConfig:
        return search_config(spec, k, backend)

    for backend in spec.backends:  # warm-up (thread pools, kernels), outside the measurements
        backward_search(
            data.expert[:200], data.imperfect[:2000], data.imperfect_episode_index[:2000], config(backend, 2)
        )
    for k in spec.ks:
        reference: np.ndarray | None = None
        cache = _reference_cache_path(spec, k)
        for backend in spec.backends:
            if backend == "exact" and cache is not None and cache.exists():
                stored = np.load(cache)
                reference = np.unpackbits(stored["retrieved"], count=spec.n_imperfect).astype(bool)
                payload = json.loads(str(stored["measurement"]))
                payload["extra"]["cached"] = str(cache)
                emit(f"k={k}/{backend}", payload)
                continue
            m, result = timed_search(data, config(backend, k), spec)
            retrieved = result.retrieved
            m.extra = {
                "retrieved": result.num_retrieved,
                "counts": [int(c) for c in result.counts],
                "radius": result.radius,
                "phase_seconds": result.seconds,
                "agreement": None if result.agreement is None else asdict(result.agreement),
            }
            del result
            if backend == "exact":
                reference = retrieved
                if cache is not None:
                    cache.parent.mkdir(parents=True, exist_ok=True)
                    np.savez(cache, retrieved=np.packbits(retrieved), measurement=json.dumps(asdict(m)))
            elif reference is not None:
                union = int((reference | retrieved).sum())
                m.extra["jaccard"] = int((reference & retrieved).sum()) / union if union else 1.0
            emit(f"k={k}/{backend}", asdict(m))


def _reference_cache_path(spec: WorkerSpec, k: int) -> Path | None:
    """Where ``--reference-cache`` keeps the exact result of (|D_o|, |D_e|, dim, K) and the settings."""
    if spec.reference_cache is None:
        return None
    name = (
        f"exact_{spec.n_imperfect}x{spec.n_expert}_d{spec.dim}_k{k}_s{spec.seed}_delta{spec.delta}_"
        f"{spec.mode}_{spec.dtype}.npz"
    )
    return Path(spec.reference_cache) / name


# --------------------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------------------


def parse_count(text: str) -> list[int]:
    """Parses ``10k``, ``1M``, ``50000`` or a comma-separated list of them.

    Args:
        text: One argument.

    Returns:
        The counts it names.
    """
    counts = []
    for token in filter(None, text.replace("_", "").split(",")):
        match = re.fullmatch(r"(\d+(?:\.\d+)?)([kKmM]?)", token.strip())
        if match is None:
            raise argparse.ArgumentTypeError(f"not a count: {token!r} (use e.g. 10000, 10k or 1M)")
        scale = {"": 1, "k": 1_000, "m": 1_000_000}[match.group(2).lower()]
        counts.append(int(float(match.group(1)) * scale))
    return counts


def _flatten(values: Sequence[list[int]] | None) -> list[int] | None:
    return None if values is None else [v for group in values for v in group]


def machine_description(threads: int, device: str) -> list[str]:
    """Header lines naming the machine and the software.

    Args:
        threads: torch intra-op threads of the workers.
        device: Torch device of the workers.

    Returns:
        Markdown bullet lines.
    """
    import torch

    cpu = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo") as f:
            match = re.search(r"^model name\s*:\s*(.+)$", f.read(), flags=re.MULTILINE)
        if match:
            cpu = match.group(1).strip()
    except OSError:
        pass
    omp = os.environ.get("OMP_NUM_THREADS", f"{threads} (set for the workers)")
    lines = [
        f"- machine: {cpu}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}",
        f"- torch {torch.__version__}, numpy {np.__version__}, Python {platform.python_version()}; "
        f"torch.set_num_threads({threads}), OMP_NUM_THREADS={omp}",
        f"- device: {device}",
    ]
    if device.startswith("cuda") and torch.cuda.is_available():
        lines[-1] += f" ({torch.cuda.get_device_name(device)})"
    return lines


def _mib(n_bytes: float) -> str:
    return f"{n_bytes / MIB:.0f}" if n_bytes >= 10 * MIB else f"{n_bytes / MIB:.1f}"


def _count(n: int) -> str:
    if n >= 1_000_000 and n % 1_000_000 == 0:
        return f"{n // 1_000_000}M"
    if n >= 1_000 and n % 1_000 == 0:
        return f"{n // 1_000}k"
    return str(n)


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    right = [i for i in range(len(header)) if i >= 2]

    def line(cells: list[str]) -> str:
        padded = [
            c.rjust(w) if i in right else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ]
        return markdown_row(padded)

    sep = (
        "|"
        + "|".join(("-" * (w + 1) + ":") if i in right else "-" * (w + 2) for i, w in enumerate(widths))
        + "|"
    )
    return "\n".join([line(header), sep, *(line(r) for r in rows)])


def run_pair(spec: WorkerSpec, timeout: float | None) -> dict[str, Any]:
    """Runs one worker process and collects what it reports.

    Args:
        spec: The pair to measure.
        timeout: Seconds before the worker is stopped (its finished measurements are kept), None for no limit.

    Returns:
        ``{"info": ..., "one_pass": ..., "k=<K>": ...}`` for the measurements that finished, plus ``"error"``
        when the worker failed or was stopped.
    """
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", str(spec.threads))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(asdict(spec))]
    results: dict[str, Any] = {}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    stderr: list[str] = []

    def read_stdout() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith(WORKER_MARKER):
                key, payload = json.loads(line[len(WORKER_MARKER) :])
                results[key] = payload

    def read_stderr() -> None:
        assert proc.stderr is not None
        stderr.extend(proc.stderr)

    readers = [
        threading.Thread(target=read_stdout, daemon=True),
        threading.Thread(target=read_stderr, daemon=True),
    ]
    for reader in readers:
        reader.start()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        results["error"] = f"stopped by --timeout after {timeout:.0f} s"
    for reader in readers:
        reader.join()
    if proc.returncode != 0 and "error" not in results:
        tail = [line.strip() for line in stderr if line.strip()][-1:] or ["no output"]
        results["error"] = f"worker exited {proc.returncode}: {tail[0]}"
    return results


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's flags (the grid, the search settings, the measurement, the worker mode)."""
    from lerobot_sbr.engine.search import SearchConfig

    defaults = SearchConfig()
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sizes", nargs="+", type=parse_count, help="|D_o| values (default 10k 100k 1M)")
    parser.add_argument("--experts", nargs="+", type=parse_count, help="|D_e| values (default 5k 50k)")
    parser.add_argument("--k", nargs="+", type=parse_count, help="K values (default 1 10)")
    parser.add_argument(
        "--threads", type=int, default=2, help="torch.set_num_threads of the workers (default 2)"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"tiny smoke grid (|D_o| {QUICK_GRID['sizes']}, |D_e| {QUICK_GRID['experts']}, "
        f"K {QUICK_GRID['k']}) for the lists not given",
    )
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--query-chunk", type=int, default=defaults.query_chunk)
    parser.add_argument("--reference-chunk", type=int, default=defaults.reference_chunk)
    parser.add_argument("--dtype", default=defaults.dtype, choices=["float32", "float64"])
    parser.add_argument("--delta", type=float, default=defaults.delta, help="δ (default %(default)s)")
    parser.add_argument("--gamma", type=float, default=defaults.gamma)
    parser.add_argument("--mode", default=defaults.mode, choices=["literal", "trace"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--min-time",
        type=float,
        default=1.0,
        help="repeat a call (at most 5 times, best time kept) until this many seconds are spent",
    )
    parser.add_argument(
        "--max-pairs",
        type=float,
        default=1e10,
        help="skip pairs with |D_o| x |D_e| above this (default 1e10: 1M x 50k is skipped)",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="seconds per (|D_o|, |D_e|) worker; measurements finished before it are kept",
    )
    parser.add_argument(
        "--dim",
        type=int,
        default=LATENT_DIM,
        help="latent dimension of the synthetic data (default %(default)s)",
    )
    parser.add_argument(
        "--backend",
        nargs="+",
        default=["exact"],
        choices=["exact", "faiss"],
        help="search backends to compare (default: exact alone, the one-pass ratio table); with faiss, "
        "one table of time, speed-up, Jaccard vs exact and peak RSS per backend",
    )
    parser.add_argument("--faiss-index", default=defaults.faiss_index, choices=["auto", "flat", "ivf"])
    parser.add_argument("--faiss-nprobe", type=int, default=defaults.faiss_nprobe)
    parser.add_argument(
        "--reference-cache",
        help="folder keeping each exact result of a --backend run, reused (not rerun) when present",
    )
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    return parser


def worker_main(spec_json: str) -> int:
    """``--worker``: measures one pair, printing each result on a marked stdout line for :func:`run_pair`."""

    def emit(key: str, payload: dict[str, Any]) -> None:
        print(WORKER_MARKER + json.dumps([key, payload]), flush=True)

    run_worker(WorkerSpec(**json.loads(spec_json)), emit)
    return 0


def validate_search_settings(args: argparse.Namespace, ks: list[int]) -> None:
    """Raises the search's own error for settings it would refuse, before any worker starts."""
    from lerobot_sbr.engine.search import SearchConfig

    SearchConfig(
        delta=args.delta,
        k=max(ks),
        gamma=args.gamma,
        mode=args.mode,
        query_chunk=args.query_chunk,
        reference_chunk=args.reference_chunk,
        device=args.device,
        dtype=args.dtype,
        faiss_index=args.faiss_index,
        faiss_nprobe=args.faiss_nprobe,
    ).validate()


def print_preamble(args: argparse.Namespace, argv: Sequence[str] | None, element: int) -> None:
    """The report's title and its bullet lines: machine, search settings, data, memory method, command."""
    print("## Backward search scaling (lerobot_sbr.engine.search.backward_search)\n")
    for line in machine_description(args.threads, args.device):
        print(line)
    print(
        f"- search: δ={args.delta}, γ={args.gamma}, mode={args.mode}, dtype={args.dtype}, "
        f"query_chunk={args.query_chunk}, reference_chunk={args.reference_chunk} "
        f"(full block {args.query_chunk}x{args.reference_chunk}x{element} B = "
        f"{_mib(args.query_chunk * args.reference_chunk * element)} MiB)"
    )
    print(
        f"- data: synthetic latents (dim {args.dim}, {TASK_DIM}-d task state), random-walk episodes of "
        f"100-200 frames, seed {args.seed}"
    )
    print(f"- peak memory: {memory_method()}, after gc + malloc_trim; one worker process per (|D_o|, |D_e|)")
    shown = sys.argv[1:] if argv is None else list(argv)
    print(f"- command: {Path(sys.argv[0]).name} {' '.join(shown)}\n", flush=True)


def table_header(cuda: bool) -> list[str]:
    """Column names of the report's table (a GPU-peak column on CUDA)."""
    header = [
        "|D_o|",
        "|D_e|",
        "K",
        "retrieved (% D_o)",
        "one pass s",
        "search s",
        "ratio",
        "model ratio",
        "ratio/model",
        "≤1.3x",
        "pass ΔRSS MiB",
        "search ΔRSS MiB",
        "block MiB",
        "inputs MiB",
        "ΔRSS/block",
    ]
    if cuda:
        header.insert(12, "search GPU peak MiB")
    return header


@dataclass
class Report:
    """What the grid's pairs add to the report: table rows, notes, and (|D_o| x |D_e|, ΔRSS) per search."""

    rows: list[list[str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    memory_points: list[tuple[int, int]] = field(default_factory=list)


def add_pair(report: Report, n_o: int, n_e: int, ks: list[int], res: dict[str, Any], cuda: bool) -> None:
    """Adds one pair's rows (one per K) and notes to ``report``, from what its worker reported."""
    pair = f"|D_o|={_count(n_o)} x |D_e|={_count(n_e)}"
    if "error" in res:
        done = [key for key in ("one_pass", *(f"k={k}" for k in ks)) if key in res]
        report.notes.append(f"{pair}: {res['error']} (finished: {', '.join(done) or 'nothing'})")
    if "one_pass" not in res:
        return
    info, one = res["info"], res["one_pass"]
    for k in ks:
        s = res.get(f"k={k}")
        if s is None:  # stopped by --timeout or failed: show the one pass, mark the search missing
            missing = [_count(n_o), _count(n_e), str(k), "not finished", f"{one['seconds']:.3f}"]
            missing += ["-"] * 5 + [_mib(one["rss_growth"]), "-", _mib(info["block_bytes"])]
            report.rows.append([*missing, _mib(info["input_bytes"]), "-"])
            if cuda:
                report.rows[-1].insert(12, "-")
            continue
        retrieved = s["extra"]["retrieved"]
        ratio = s["seconds"] / one["seconds"]
        model = 1 + retrieved / n_e
        row = [
            _count(n_o),
            _count(n_e),
            str(k),
            f"{retrieved} ({100 * retrieved / n_o:.1f}%)",
            f"{one['seconds']:.3f}",
            f"{s['seconds']:.3f}",
            f"{ratio:.2f}",
            f"{model:.2f}",
            f"{ratio / model:.2f}",
            ("yes" if ratio <= 1.3 else "NO") if k == 10 else "-",
            _mib(one["rss_growth"]),
            _mib(s["rss_growth"]),
            _mib(info["block_bytes"]),
            _mib(info["input_bytes"]),
            f"{s['rss_growth'] / info['block_bytes']:.2f}",
        ]
        if cuda:
            row.insert(12, _mib(s["cuda_peak"]))
        report.rows.append(row)
        report.memory_points.append((n_o * n_e, s["rss_growth"]))
        phases = ", ".join(f"{p} {v:.2f} s" for p, v in s["extra"]["phase_seconds"].items())
        report.notes.append(
            f"{pair}, K={k}: radius {s['extra']['radius']:.3f}, expert-like "
            f"{s['extra']['expert_like']}, retrieved per step {s['extra']['counts']}; {phases}; "
            f"best of {s['repeats']} run(s), one pass best of {one['repeats']}"
        )


def print_results(report: Report, header: list[str], element: int) -> None:
    """The table, its legend, the memory summary and the notes."""
    print(_markdown_table(header, report.rows))
    print(
        "\n*ratio* = search / one pass (same worker process); *model ratio* = 1 + |D_u| / |D_e|, what the "
        "incremental update costs in distances (|D_o| x (|D_e| + |D_u|)); *ratio/model* > 1 is overhead "
        "beyond that; *ΔRSS* = peak RSS growth during the call; *block* = min(query_chunk, |D_o|) x "
        "min(reference_chunk, |D_e|) floats; *inputs* = z_o + z_e."
    )
    if report.memory_points:
        lo, hi = min(report.memory_points), max(report.memory_points)
        growth = [m for _, m in report.memory_points]
        print(
            f"\nMemory: search ΔRSS {_mib(min(growth))}-{_mib(max(growth))} MiB over the grid while "
            f"|D_o| x |D_e| grows {hi[0] / lo[0]:.0f}x ({lo[0]:.1e} -> {hi[0]:.1e}); the full distance "
            f"matrix of the largest pair would be {_mib(hi[0] * element)} MiB."
        )
    if report.notes:
        print()
        for note in report.notes:
            print(f"- {note}")


def worker_spec(args: argparse.Namespace, n_o: int, n_e: int, ks: list[int]) -> WorkerSpec:
    """The worker settings of the pair (|D_o|, |D_e|) = (``n_o``, ``n_e``)."""
    return WorkerSpec(
        n_o,
        n_e,
        ks,
        args.threads,
        args.device,
        args.query_chunk,
        args.reference_chunk,
        args.dtype,
        args.delta,
        args.gamma,
        args.mode,
        args.seed,
        args.min_time,
        args.dim,
        list(dict.fromkeys(args.backend)),
        args.faiss_index,
        args.faiss_nprobe,
        args.reference_cache,
    )


def backend_header() -> list[str]:
    """Column names of the ``--backend`` table."""
    return [
        "|D_o|",
        "|D_e|",
        "K",
        "backend",
        "retrieved (% D_o)",
        "seconds",
        "speed-up vs exact",
        "Jaccard vs exact",
        "agreement (sample)",
        "peak RSS MiB",
        "ΔRSS MiB",
    ]


def add_backend_pair(report: Report, n_o: int, n_e: int, spec: WorkerSpec, res: dict[str, Any]) -> None:
    """Adds one pair's ``--backend`` rows (one per K and backend) and notes to ``report``."""
    pair = f"|D_o|={_count(n_o)} x |D_e|={_count(n_e)}"
    if "error" in res:
        report.notes.append(f"{pair}: {res['error']}")
    for k in spec.ks:
        exact = res.get(f"k={k}/exact")
        for backend in spec.backends:
            s = res.get(f"k={k}/{backend}")
            if s is None:
                report.rows.append([_count(n_o), _count(n_e), str(k), backend, "not finished"] + ["-"] * 6)
                continue
            extra = s["extra"]
            speedup = f"{exact['seconds'] / s['seconds']:.1f}x" if exact and backend != "exact" else "-"
            agreement = extra.get("agreement")
            report.rows.append(
                [
                    _count(n_o),
                    _count(n_e),
                    str(k),
                    backend + (" (cached)" if "cached" in extra else ""),
                    f"{extra['retrieved']} ({100 * extra['retrieved'] / n_o:.1f}%)",
                    f"{s['seconds']:.2f}",
                    speedup,
                    f"{extra['jaccard']:.4f}" if "jaccard" in extra else "-",
                    f"{agreement['final_agreement']:.4f}" if agreement else "-",
                    _mib(s.get("peak_rss", 0)),
                    _mib(s["rss_growth"]),
                ]
            )
            phases = ", ".join(f"{p} {v:.2f} s" for p, v in extra["phase_seconds"].items())
            note = f"{pair}, K={k}, {backend}: radius {extra['radius']:.4f}, per step {extra['counts']}"
            note += f"; {phases}"
            if agreement:
                note += (
                    f"; sample of {agreement['sample_size']}: F_0 verdict agreement "
                    f"{agreement['expert_agreement']:.4f}, max relative error of the nearest-expert distance "
                    f"{agreement['max_relative_error']:.2e} (mean {agreement['mean_relative_error']:.2e})"
                )
            report.notes.append(note + f"; best of {s['repeats']} run(s)")


def run_grid(
    args: argparse.Namespace, sizes: list[int], experts: list[int], ks: list[int], cuda: bool
) -> Report:
    """Runs a worker per (|D_o|, |D_e|) pair (skipping those over ``--max-pairs``) and collects the report."""
    report = Report()
    for n_o in sizes:
        for n_e in experts:
            pair = f"|D_o|={_count(n_o)} x |D_e|={_count(n_e)}"
            if n_o * n_e > args.max_pairs:
                report.notes.append(
                    f"{pair}: skipped, {n_o * n_e:.1e} distances per pass > --max-pairs {args.max_pairs:.0e}"
                )
                continue
            spec = worker_spec(args, n_o, n_e, ks)
            with Stopwatch() as watch:
                res = run_pair(spec, args.timeout)
            print(f"[{pair}: {watch.seconds:.1f} s]", file=sys.stderr, flush=True)
            if spec.backends == ["exact"]:
                add_pair(report, n_o, n_e, ks, res, cuda)
            else:
                add_backend_pair(report, n_o, n_e, spec, res)
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """Parses the flags, runs the grid and prints the markdown report.

    Args:
        argv: Command-line arguments (``sys.argv[1:]`` when None).

    Returns:
        Process exit status.
    """
    args = build_parser().parse_args(argv)
    if args.worker is not None:
        return worker_main(args.worker)

    grid = QUICK_GRID if args.quick else FULL_GRID
    sizes = _flatten(args.sizes) or grid["sizes"]
    experts = _flatten(args.experts) or grid["experts"]
    ks = _flatten(args.k) or grid["k"]
    validate_search_settings(args, ks)
    element = 4 if args.dtype == "float32" else 8
    cuda = args.device.startswith("cuda")
    print_preamble(args, argv, element)
    with Stopwatch() as total:
        report = run_grid(args, sizes, experts, ks, cuda)
        if args.backend == ["exact"]:
            print_results(report, table_header(cuda), element)
        else:
            print(_markdown_table(backend_header(), report.rows))
            print(
                "\n*speed-up* = exact seconds / backend seconds (same worker, or the cached exact run); "
                "*Jaccard* = |A ∩ B| / |A ∪ B| of the retrieved sets; *agreement* = fraction of a random "
                "sample whose within-radius verdict matches exact distances to the final reference set; "
                "*peak RSS* = the worker's peak resident set during the call (inputs included)."
            )
            if report.notes:
                print()
                for note in report.notes:
                    print(f"- {note}")
    print(f"\nTotal wall time {total.seconds:.0f} s.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
