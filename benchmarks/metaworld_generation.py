"""MetaWorld generator benchmark: success rate of every episode kind, and generation time per episode.

For each task, two datasets are generated with ``lerobot_sbr.sim.metaworld_data.write_metaworld_dataset``:

1. state only (``--image-size 0``): ``--n-per-kind`` episodes of every kind (expert and each imperfect kind).
   Its labels give the success rate per kind (an episode succeeds when its last frame's ``next.success`` is
   true) and its run gives the simulation time per episode;
2. with cameras (``--cameras``, ``--image-size``): ``--n-per-kind-cameras`` episodes of every kind, for the
   time per episode with rendering.

Camera frames do not change the rollouts, so the success rates hold for both. Times per episode are per
kind (simulation + rendering of that kind's episodes, which end early when they succeed) and, per task,
the whole run's wall time over its episodes (dataset writing and AV1 video encoding included).

Run (from the repository root, with the ``[sim]`` extra installed)::

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 .venv/bin/python benchmarks/metaworld_generation.py \\
        --n-per-kind 10 --n-per-kind-cameras 2
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import cpu_name, markdown_row, set_env_defaults  # noqa: E402

set_env_defaults()  # before numpy (OMP_NUM_THREADS) and MuJoCo (MUJOCO_GL) are imported

import numpy as np  # noqa: E402

logger = logging.getLogger("metaworld_generation")


def _per_kind_seconds(report) -> dict[str, list[float]]:
    out: dict[str, list[float]] = defaultdict(list)
    for episode, seconds in zip(report.labels["episodes"], report.sim_seconds, strict=True):
        out[episode["kind"]].append(seconds)
    return out


def _per_kind_frames(report) -> dict[str, list[int]]:
    out: dict[str, list[int]] = defaultdict(list)
    for episode in report.labels["episodes"]:
        out[episode["kind"]].append(episode["length"])
    return out


def run_task(task: str, args: argparse.Namespace, workdir: Path) -> dict:
    """Both runs of one task; returns rates and timings."""
    from lerobot_sbr.sim.metaworld_data import IMPERFECT_KINDS, MetaWorldDataConfig, write_metaworld_dataset

    kinds = list(IMPERFECT_KINDS)
    result: dict = {"task": task}
    for label, n, image_size in (
        ("state", args.n_per_kind, 0),
        ("cameras", args.n_per_kind_cameras, args.image_size),
    ):
        if n <= 0:
            continue
        config = MetaWorldDataConfig(
            task=task,
            n_expert=n,
            n_imperfect=n * len(kinds),
            episode_length=args.episode_length,
            image_size=image_size,
            cameras=tuple(args.cameras),
            seed=args.seed,
            mix=tuple(kinds),
        )
        logger.info("%s: %s run, %d episodes", task, label, config.n_expert + config.n_imperfect)
        report = write_metaworld_dataset(workdir / f"{task}_{label}", config, force=True)
        n_episodes = config.n_expert + config.n_imperfect
        result[label] = {
            "episodes": n_episodes,
            "wall_s_per_episode": report.seconds / n_episodes,
            "success_rate": report.labels["success_rate"],
            "sim_s_per_episode": {k: float(np.mean(v)) for k, v in _per_kind_seconds(report).items()},
            "frames_per_episode": {k: float(np.mean(v)) for k, v in _per_kind_frames(report).items()},
        }
    return result


def format_table(results: list[dict], args: argparse.Namespace) -> str:
    """One markdown table: a row per (task, kind), then a row per task with whole-run times."""
    cams = f"{'+'.join(args.cameras)} {args.image_size}px"
    lines = [
        f"| task | kind | success (state run) | frames/ep | s/ep state only | s/ep with cameras ({cams}) |",
        "|---|---|---|---|---|---|",
    ]
    for res in results:
        state, cameras = res.get("state"), res.get("cameras")
        kinds = list((state or cameras)["success_rate"])
        for kind in kinds:
            cells = [res["task"], kind]
            if state:
                rate = state["success_rate"][kind]
                cells += [
                    f"{rate['successes']}/{rate['episodes']} ({100 * rate['rate']:.0f}%)",
                    f"{state['frames_per_episode'][kind]:.0f}",
                    f"{state['sim_s_per_episode'][kind]:.2f}",
                ]
            else:
                cells += ["-", f"{cameras['frames_per_episode'][kind]:.0f}", "-"]
            cells.append(f"{cameras['sim_s_per_episode'][kind]:.2f}" if cameras else "-")
            lines.append(markdown_row(cells))
        whole = [
            res["task"],
            "**whole run, incl. writing/encoding**",
            "",
            "",
            f"{state['wall_s_per_episode']:.2f} ({state['episodes']} ep)" if state else "-",
            f"{cameras['wall_s_per_episode']:.2f} ({cameras['episodes']} ep)" if cameras else "-",
        ]
        lines.append(markdown_row(whole))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point; prints the table (and writes ``--json`` if given)."""
    from lerobot_sbr.sim.metaworld_data import BENCHMARK_TASKS
    from lerobot_sbr.sim.metaworld_sim import DEFAULT_CAMERAS, render_backend

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(BENCHMARK_TASKS))
    p.add_argument("--n-per-kind", type=int, default=10, help="Episodes per kind, state-only run.")
    p.add_argument("--n-per-kind-cameras", type=int, default=2, help="Episodes per kind, camera run.")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--cameras", nargs="+", default=list(DEFAULT_CAMERAS))
    p.add_argument("--episode-length", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workdir", help="Where to write the datasets (default: a temporary folder).")
    p.add_argument("--json", help="Also write the results to this JSON file.")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    for noisy in ("lerobot", "datasets", "huggingface_hub", "OpenGL"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    import datasets

    datasets.disable_progress_bars()

    with tempfile.TemporaryDirectory(prefix="mw_bench_") as tmp:
        workdir = Path(args.workdir) if args.workdir else Path(tmp)
        results = [run_task(task, args, workdir) for task in args.tasks]
    print(
        f"MetaWorld generation, {cpu_name()}, {os.cpu_count()} CPUs, "
        f"load avg {os.getloadavg()[0]:.1f}, MUJOCO_GL={render_backend()}, "
        f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, episode length <= {args.episode_length}, "
        f"seed {args.seed}"
    )
    print(format_table(results, args))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
